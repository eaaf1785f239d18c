"""The runnable examples of docs/environment.md run.

Examples on generated scenes (``toy_scene``) are executed; the HER training example is
left to tests/test_env_checkers.py::test_her_replay_buffer_trains, which runs the same
HerReplayBuffer set-up smaller (torch on these shared cores makes it the slowest test).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "environment.md"
BLOCKS = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
RUNNABLE = [block for block in BLOCKS if "toy_scene" in block and "HerReplayBuffer" not in block]


def test_the_doc_has_runnable_examples():
    assert len(RUNNABLE) >= 2


@pytest.mark.parametrize("index", range(len(RUNNABLE)))
def test_doc_example_runs(index, capsys):
    exec(compile(RUNNABLE[index], f"{DOC.name}[example {index}]", "exec"), {"__name__": "__doc_example__"})
