"""The wireframe model's geometric failure: a vertex sphere passes through the face opening of the cube
below, where the spherocube's face carries it (benchmarks/wireframe_failure.py, docs/speed_accuracy.md)."""

from twin.stacked import stacked_height


def test_offset_stacked_cube_sinks_into_a_wireframe_but_rests_on_a_spherocube():
    sphero = stacked_height("spherocube", t_s=0.1)
    wire = stacked_height("wireframe", t_s=0.1)
    assert abs(sphero["height_d"] - 1.0) < 0.01 and sphero["min_height_d"] > 0.99
    assert wire["height_d"] < 0.5  # the two cubes interpenetrate by more than half a side
