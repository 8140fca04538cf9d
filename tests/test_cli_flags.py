"""One flag convention across ``quench``, ``twin`` and ``sweep`` (the REST fields' names), the older
short names kept as aliases; ``twin --preset`` and ``--material``; where ``quench`` writes its CSV."""

from __future__ import annotations

import pytest

from server.cli import build_parser

NEW_AND_OLD = [("--f0-hz", "--f0", "f0_hz", "100"), ("--f-hz", "--f", "f_hz", "70"),
               ("--prep-s", "--prep", "prep_s", "2.5")]
BASE = {"quench": ["quench", "--gamma-f", "3.4"], "twin": ["twin", "--gamma-f", "3.4"],
        "sweep": ["sweep", "--gamma-f", "3.4"]}


@pytest.mark.parametrize("command", sorted(BASE))
@pytest.mark.parametrize(("new", "old", "dest", "value"), NEW_AND_OLD)
def test_new_flag_and_its_alias_set_the_same_value(command, new, old, dest, value):
    parser = build_parser()
    by_new = parser.parse_args([*BASE[command], new, value])
    by_old = parser.parse_args([*BASE[command], old, value])
    assert getattr(by_new, dest) == getattr(by_old, dest) == float(value)


@pytest.mark.parametrize("command", sorted(BASE))
def test_every_command_lists_the_new_names(command, capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args([command, "--help"])
    text = capsys.readouterr().out
    for new, old, _, _ in NEW_AND_OLD:
        assert f"{new} {dest_metavar(new)}, {old}" in text


def dest_metavar(flag: str) -> str:
    return flag.lstrip("-").replace("-", "_").upper()


def test_twin_preset_demo_sets_the_run_and_flags_override_it():
    from server.commands.twin import resolved
    from twin.presets import RUN_PRESETS

    demo = RUN_PRESETS["demo"]
    values, accuracy = resolved(build_parser().parse_args(["twin", "--preset", "demo"]))
    assert (values["gamma_f"], values["lattice"], values["duration"]) == (
        demo.gamma_f, demo.lattice, demo.duration)
    assert accuracy == demo.preset
    values, _ = resolved(build_parser().parse_args(["twin", "--preset", "demo", "--duration", "3"]))
    assert values["duration"] == 3.0 and values["gamma_f"] == demo.gamma_f


def test_twin_accuracy_preset_and_unknown_preset():
    from server.commands.twin import resolved

    values, accuracy = resolved(build_parser().parse_args(["twin", "--gamma-f", "3.5", "--preset", "draft"]))
    assert accuracy == "draft" and values["gamma_f"] == 3.5 and values["lattice"] == 10
    with pytest.raises(ValueError, match="allowed draft, standard, reference, demo"):
        resolved(build_parser().parse_args(["twin", "--gamma-f", "3.5", "--preset", "fast"]))


def test_twin_material_flag_is_the_sweeps(capsys):
    from server.cli import main

    args = build_parser().parse_args(["twin", "--gamma-f", "3.5", "--material", "friction_cube=0.2",
                                      "--material", "k_n=5e4"])
    assert args.material == ["friction_cube=0.2", "k_n=5e4"]
    assert main(["twin", "--gamma-f", "3.5", "--material", "stickiness=1"]) == 2
    assert "not a twin.scene.Materials field" in capsys.readouterr().err


def test_quench_csv_goes_to_the_data_folder(monkeypatch, tmp_path):
    from server.commands.quench import default_csv_path

    monkeypatch.setenv("SHAKELAB_DATA_DIR", str(tmp_path / "lab"))
    path = default_csv_path()
    assert path.startswith(str(tmp_path / "lab" / "quench" / "quench-")) and path.endswith(".csv")
    assert (tmp_path / "lab" / "quench").is_dir()
