"""Shared command-line options: -v/-q/--no-progress on every command, logging, closed pipes."""

import argparse
import logging
import subprocess
import sys

import pytest

from needlesim.cli import build_parser, main
from needlesim.commandline import apply_common_options, configure_logging, show_progress


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_every_command_takes_verbosity_and_the_progress_switch():
    commands = _subcommands()
    assert {"info", "plan", "prepare", "phantom", "evaluate", "render", "export"} <= set(commands)
    for name, sub in commands.items():
        options = {o for a in sub._actions for o in a.option_strings}
        assert {"-v", "--verbose", "-q", "--quiet", "--no-progress"} <= options, name


def test_quiet_is_kept_as_an_alias_of_no_progress(monkeypatch):
    monkeypatch.setattr("needlesim.commandline.stderr_is_terminal", lambda: True)
    sub = _subcommands()["prepare"]
    args = apply_common_options(sub.parse_args(["--cohort"]))
    assert not args.no_progress and show_progress(args)
    args = apply_common_options(sub.parse_args(["--cohort", "--quiet"]))
    assert args.no_progress and not show_progress(args)
    args = apply_common_options(sub.parse_args(["--cohort", "--no-progress"]))
    assert args.no_progress and args.quiet == 0


def test_progress_bars_only_on_a_terminal(monkeypatch):
    sub = _subcommands()["prepare"]
    monkeypatch.setattr("needlesim.commandline.stderr_is_terminal", lambda: False)
    assert apply_common_options(sub.parse_args(["--cohort"])).no_progress  # a log file or a pipe: no \r noise
    monkeypatch.setattr("needlesim.commandline.stderr_is_terminal", lambda: True)
    assert not apply_common_options(sub.parse_args(["--cohort"])).no_progress


def test_log_levels_follow_verbosity(capsys):
    log = logging.getLogger("needlesim.test_cli_common")
    configure_logging(0)
    log.info("info shown")
    log.debug("debug hidden")
    configure_logging(-1)
    log.info("info hidden")
    log.warning("warning shown")
    configure_logging(1)
    log.debug("debug shown")
    err = capsys.readouterr().err
    assert "info shown" in err and "warning shown" in err and "debug shown" in err
    assert "hidden" not in err
    configure_logging(0)


def test_errors_are_logged_even_when_very_quiet(tmp_path, capsys):
    assert main(["info", "-qq", "--scene", str(tmp_path / "missing.npz")]) == 2
    assert "missing.npz" in capsys.readouterr().err


def test_a_closed_pipe_ends_quietly(tmp_path):
    from needlesim.synthetic import toy_scene

    path = toy_scene().save(tmp_path / "toy.npz")
    points = [w for i in range(4000) for w in ("--point", str(30 + i % 5), "32", "40")]
    proc = subprocess.Popen([sys.executable, "-m", "needlesim", "clearance", "--scene", str(path), "--json", *points],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.read(100)
    proc.stdout.close()  # like `| head -c 100`
    err = proc.stderr.read().decode()
    assert proc.wait() == 141
    assert "Traceback" not in err and "BrokenPipe" not in err


def test_no_help_text_shows_a_doubled_percent_sign():
    for name, sub in _subcommands().items():
        assert "%%" not in sub.format_help(), name  # descriptions are not %-formatted: one % prints as is


def test_verbose_shows_the_planners_debug_messages(capsys):
    assert main(["plan", "--scene", "default", "--planner", "straight", "-v"]) == 0
    err = capsys.readouterr().err
    assert "DEBUG needlesim.planners.base: straight: reached" in err and "validation: ok" in err
    assert main(["plan", "--scene", "default", "--planner", "straight"]) == 0
    assert "DEBUG" not in capsys.readouterr().err
    configure_logging(0)
