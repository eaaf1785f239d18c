"""Package-level behaviour: registration, lazy imports, the command line."""

import subprocess
import sys

import gymnasium
import pytest

import needlesim
from needlesim.cli import main


def test_both_environments_carry_the_time_limit_of_their_config(tmp_path):
    from needlesim.synthetic import toy_scene

    path = toy_scene().save(tmp_path / "toy.npz")
    assert needlesim.MAX_EPISODE_STEPS == 30
    for env_id in (needlesim.ENV_ID, needlesim.GOAL_ENV_ID):
        assert gymnasium.spec(env_id).max_episode_steps is None  # no time limit: the depth ends episodes
        assert gymnasium.make(env_id, scenes=str(path)).unwrapped.config.max_steps == 30


def test_import_needlesim_loads_no_heavy_library():
    code = (
        "import sys, needlesim; from needlesim import distance;"
        "heavy = [m for m in ('mujoco', 'torch', 'ompl', 'stable_baselines3') if m in sys.modules];"
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_cli_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    for command in ("info", "clearance", "phantom", "prepare", "plan", "render", "slices", "evaluate"):
        assert command in text


def test_cli_reports_a_missing_scene_file_in_one_line(tmp_path, capsys):
    code = main(["info", "--scene", str(tmp_path / "nope.npz")])
    assert code == 2
    assert "nope.npz" in capsys.readouterr().err


def test_cli_lets_programming_errors_surface(monkeypatch, capsys):
    """A TypeError is a bug, not bad input: it is shown with its traceback and a request to
    report it, exit code 1 (exit code 2 with a one-line message is for ValueError / OSError only)."""
    import needlesim.cli.scene as scene_commands

    def broken(args):
        raise TypeError("unsupported operand type(s) for +: 'int' and 'str'")

    monkeypatch.setattr(scene_commands, "_info", broken)
    assert main(["info", "--scene", "whatever.npz"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "TypeError: unsupported operand" in err and "please report it" in err

    def bad_input(args):
        raise ValueError("--scene: not a scene")

    monkeypatch.setattr(scene_commands, "_info", bad_input)
    assert main(["info", "--scene", "whatever.npz"]) == 2
    assert "needlesim info: error: --scene: not a scene" in capsys.readouterr().err


def test_clearance_command_prints_signed_distances(tmp_path, capsys):
    from needlesim.synthetic import toy_scene

    path = toy_scene().save(tmp_path / "toy.npz")
    assert main(["clearance", "--scene", str(path), "--point", "32", "32", "40", "--json"]) == 0
    assert "clearance_mm" in capsys.readouterr().out
