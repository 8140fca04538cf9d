"""One flag convention across ``quench``, ``twin`` and ``sweep`` (the REST fields' names), the older
short names kept as aliases; ``twin --preset``, ``--material`` and ``--material-set``; where ``quench``
writes its CSV."""

from __future__ import annotations

import json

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


def test_twin_material_set_flag_reads_the_services_set(monkeypatch, tmp_path, capsys):
    """``shakelab twin --material-set NAME``: the set's fields, --material over them, reach the scene."""
    import twin.engine
    from server.calibrate import save_material_set
    from server.cli import main
    from server.database import make_engine, migrate

    monkeypatch.setenv("SHAKELAB_DATA_DIR", str(tmp_path))
    monkeypatch.delenv("SHAKELAB_DATABASE_URL", raising=False)
    engine = make_engine(f"sqlite:///{tmp_path / 'shakelab.db'}")
    migrate(engine)
    save_material_set(engine, "best", {"friction_cube": 0.3, "friction_wall": 0.25})
    scenes = []

    class Stop(ValueError):
        pass

    def fake_simulation(scene, *args, **kwargs):
        scenes.append(scene)
        raise Stop("stopped before the run")

    monkeypatch.setattr(twin.engine, "Simulation", fake_simulation)
    argv = ["twin", "--gamma-f", "3.5", "--lattice", "4", "--duration", "0.05", "--frames",
            str(tmp_path / "t.frames")]
    assert main([*argv, "--material-set", "best", "--material", "friction_wall=0.4"]) == 2
    assert "stopped before the run" in capsys.readouterr().err
    (scene,) = scenes
    assert scene.materials.friction_cube == 0.3 and scene.materials.friction_wall == 0.4
    assert main([*argv, "--material-set", "nope"]) == 2
    assert "--material-set: no material set named 'nope'; known: best" in capsys.readouterr().err
    assert len(scenes) == 1
    # shakelab sweep resolves them the same way, and its runs store them
    assert main(["sweep", "--gamma-f", "4.0", "--realizations", "1", "--lattice", "4", "--duration", "0.1",
                 "--material-set", "best", "--material", "friction_wall=0.4", "--plan-only"]) == 0
    assert '"run_ids"' in capsys.readouterr().out
    with engine.begin() as conn:
        (stored,) = conn.exec_driver_sql("SELECT materials FROM runs").fetchall()
    assert json.loads(stored[0]) == {"friction_cube": 0.3, "friction_wall": 0.4}
    assert main(["sweep", "--gamma-f", "4.0", "--lattice", "4", "--material-set", "nope", "--plan-only"]) == 2
    assert "--material-set: no material set named 'nope'; known: best" in capsys.readouterr().err


def test_quench_csv_goes_to_the_data_folder(monkeypatch, tmp_path):
    from server.commands.quench import default_csv_path

    monkeypatch.setenv("SHAKELAB_DATA_DIR", str(tmp_path / "lab"))
    path = default_csv_path()
    assert path.startswith(str(tmp_path / "lab" / "quench" / "quench-")) and path.endswith(".csv")
    assert (tmp_path / "lab" / "quench").is_dir()
