"""The README's first-run command list: found, in order, and every needlesim line parses.

The wheel smoke test runs the list itself (scripts/readme_commands.py after
``pip install needlesim[all]``); this test keeps the list and the parsers from drifting apart
in seconds.
"""

from __future__ import annotations

import importlib.util
import shlex
from pathlib import Path

import pytest

from needlesim.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("readme_commands", ROOT / "scripts" / "readme_commands.py")
readme_commands = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(readme_commands)


def test_the_list_starts_from_nothing_and_plans_on_the_shipped_scene():
    commands = readme_commands.readme_commands()
    assert len(commands) >= 10
    first_scene = next(c for c in commands if "--scene" in c or c.startswith("needlesim phantom"))
    assert first_scene.startswith("needlesim phantom") or "--scene default" in first_scene
    # a file a command reads was written by an earlier one (or is the shipped scene)
    written: set[str] = set()
    for command in commands:
        words = shlex.split(command, comments=True)
        for flag in ("--scene", "--plan"):
            if flag in words:
                value = words[words.index(flag) + 1]
                assert value == "default" or value in written, f"{command}: {value} is made by no earlier command"
        for flag in ("--out",):
            if flag in words:
                written.add(words[words.index(flag) + 1])
    assert any(shlex.split(c, comments=True)[:6] == ["needlesim", "plan", "--scene", "default", "--planner", "rrt"]
               for c in commands)


@pytest.mark.parametrize("command", readme_commands.readme_commands())
def test_every_command_parses(command):
    words = shlex.split(command, comments=True)
    if words == ["needlesim", "--help"]:
        with pytest.raises(SystemExit) as exit_:
            build_parser().parse_args(["--help"])
        assert exit_.value.code == 0
    elif words[0] == "needlesim":
        assert build_parser().parse_args(words[1:]).func is not None
    elif words[:3] == ["python", "-m", "needlesim.training.sac"]:
        from needlesim.training.cli import build_parser as training_parser

        training_parser("sac").parse_args(words[3:])
    elif words[:2] == ["python", "-m"] and words[2].startswith("needlesim."):
        assert importlib.util.find_spec(words[2]) is not None, command  # an installed module, run as written
    else:
        assert words[:3] == ["python", "-m", "rl_zoo3.train"], command
        assert '"$(needlesim config-path sac)"' in command  # the installed config, from any folder
