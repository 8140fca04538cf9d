"""Frames, checkpoints and reproducibility of the twin, and its command line."""

import numpy as np
import pytest

from drivers.protocol import QuenchProtocol
from server.cli import main
from twin.engine import Simulation
from twin.frames import FrameFileError, read_frames
from twin.scene import Materials, Scene, cubes_at

PROTO = QuenchProtocol.quench(1.68, 3.5, prep_s=0.02, f0_hz=125, f_hz=60, duration_s=0.06)


def state(sim):
    return np.concatenate([sim.pos.ravel(), sim.vel.ravel(), sim.quat.ravel(), sim.omg.ravel()])


def test_frames_file_holds_every_frame_with_random_access(tmp_path):
    seen = []
    sim = Simulation(Scene(lattice=(4, 4)), PROTO, seed=1, frame_interval_s=0.01,
                     frames_path=tmp_path / "run.frames", on_frame=seen.append)
    sim.run()
    ff = read_frames(tmp_path / "run.frames")
    assert len(ff) == len(seen) == 9  # t = -0.02 .. 0.06 every 0.01 s
    assert np.allclose(ff.times(), [f.t for f in seen])
    last = ff[-1]
    assert last.n == 16 and last.t == pytest.approx(0.06)
    assert np.allclose(last.positions, sim.pos, atol=1e-8)  # float32 in the file
    assert np.allclose(last.orientations, sim.quat, atol=1e-6)
    assert last.floor_z == pytest.approx(sim.floor_z)
    assert [f.t for f in ff] == [f.t for f in seen]
    with pytest.raises(IndexError):
        ff[9]
    (tmp_path / "bad.frames").write_bytes(b"not a frame file")
    with pytest.raises(FrameFileError, match="bad magic"):
        read_frames(tmp_path / "bad.frames")


@pytest.mark.parametrize("shared", [False, True])
def test_same_seed_same_run_and_threads_do_not_change_it(shared):
    scene = Scene(lattice=(8, 8), materials=Materials(shared_contacts=shared))  # 64 cubes: parallel kernels
    a = Simulation(scene, PROTO, seed=5, threads=1)
    a.run()
    b = Simulation(scene, PROTO, seed=5, threads=2)
    assert b.parallel and not a.parallel
    b.run()
    assert np.array_equal(state(a), state(b))
    c = Simulation(scene, PROTO, seed=6)
    c.run()
    assert not np.array_equal(state(a), state(c))


@pytest.mark.parametrize("shared", [False, True])
def test_stopped_and_resumed_run_continues_the_identical_trajectory(tmp_path, shared):
    scene = Scene(lattice=(6, 6), materials=Materials(shared_contacts=shared))
    full = Simulation(scene, PROTO, seed=2, frame_interval_s=0.01)
    full.run()
    part = Simulation(scene, PROTO, seed=2, frame_interval_s=0.01, frames_path=tmp_path / "r.frames",
                      checkpoint_path=tmp_path / "r.ckpt")
    calls = []
    part.run(should_stop=lambda: calls.append(1) or part.t >= 0.02)
    assert 0.02 <= part.t < 0.06
    resumed = Simulation.resume(tmp_path / "r.ckpt", frames_path=tmp_path / "r.frames")
    assert resumed.t == part.t
    assert resumed.materials.shared_contacts is shared  # the checkpoint keeps the law
    resumed.run()
    assert np.array_equal(state(resumed), state(full))
    times = read_frames(tmp_path / "r.frames").times()
    assert np.allclose(times, np.arange(-0.02, 0.0601, 0.01))  # no frame lost or written twice


def test_twin_command_writes_frames_and_a_checkpoint(tmp_path, capsys):
    frames = tmp_path / "cli.frames"
    rc = main(["twin", "--gamma-f", "3.0", "--duration", "0.02", "--lattice", "3", "--frames", str(frames),
               "--frame-interval", "0.01"])
    assert rc == 0
    assert len(read_frames(frames)) == 3
    assert frames.with_suffix(".ckpt").exists()
    assert "reached t = 0.0200 s" in capsys.readouterr().out
    assert main(["twin", "--duration", "0.02"]) == 2  # Γ_f missing: a clear error, not a traceback
    assert "--gamma-f is required" in capsys.readouterr().err
    assert main(["twin", "--gamma-f", "3", "--model", "cylinder", "--frames", str(frames)]) == 2
    assert "allowed shape models" in capsys.readouterr().err


def _stepped(sim, steps: int, chunk: int) -> np.ndarray:
    for _ in range(steps // chunk):
        sim._advance(chunk)
    return state(sim)


@pytest.mark.parametrize("scene", ["tumbling lattice", "thrown pair"])
def test_separation_certificates_change_no_trajectory(scene):
    """pair_block skips a pair found separated while its certificate holds, within one call of the
    step loop (twin.kernels.contacts); a call of one step holds none, so every pair is tested every
    step. A hot lattice of tumbling cubes and two spinning cubes thrown at each other from 3 mm run
    the same bit for bit both ways."""
    def sim():
        if scene == "tumbling lattice":
            return Simulation(Scene(lattice=(8, 8)), QuenchProtocol.quench(0.0, 4.25, prep_s=0, f_hz=60,
                                                                           duration_s=1.0), seed=3)
        d = Materials().side_m
        z = 0.5 * d + 2e-4
        return Simulation(Scene(lattice=(2, 1), box_m=(0.1, 0.1), gravity=(0.0, 0.0, 0.0)),
                          QuenchProtocol.quench(0.0, 1e-3, prep_s=0, f_hz=60, duration_s=1.0),
                          initial=cubes_at([[0.04, 0.05, z], [0.04 + d + 3e-3, 0.05, z]],
                                           velocities=[[0.8, 0.0, 0.0], [-0.8, 0.1, 0.0]],
                                           angular_velocities=[[0.0, 40.0, 30.0], [25.0, 0.0, -30.0]]))
    steps = 1000
    assert np.array_equal(_stepped(sim(), steps, 1), _stepped(sim(), steps, steps))
