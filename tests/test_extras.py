"""The core install and its extras: pyproject's split, the one-line "install the extra" message,
and what works with every extra's library missing (a subprocess that cannot import them)."""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

from needlesim.extras import EXTRA_OF_MODULE, MissingExtraError, missing_extra_message, requires_extra

ROOT = Path(__file__).resolve().parents[1]


def _name(requirement: str) -> str:
    """The normalised distribution name of a requirement string (PEP 503)."""
    return re.sub(r"[-_.]+", "-", re.match(r"[A-Za-z0-9_.-]+", requirement).group(0)).lower()


def _project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]


def _extra_names(extras: dict[str, list[str]], extra: str) -> set[str]:
    """Distribution names an extra installs, following ``needlesim[...]`` self-references."""
    names: set[str] = set()
    for requirement in extras[extra]:
        nested = re.fullmatch(r"needlesim\[([a-z,]+)\]", requirement)
        if nested:
            for other in nested.group(1).split(","):
                names |= _extra_names(extras, other)
        else:
            names.add(_name(requirement))
    return names


def test_every_module_of_the_table_is_installed_by_its_extra_and_not_by_the_core():
    project = _project()
    extras = project["optional-dependencies"]
    core = {_name(r) for r in project["dependencies"]}
    for module, extra in EXTRA_OF_MODULE.items():
        assert extra in extras, f"{module}: extra {extra!r} is not in pyproject"
        assert _name(module) in _extra_names(extras, extra), f"extra {extra!r} does not install {module}"
        assert _name(module) not in core, f"{module} is a core dependency"
    everything = set().union(*(_extra_names(extras, e) for e in extras if e not in ("all", "dev")))
    assert _extra_names(extras, "all") == everything  # `all` is every user-facing extra
    assert _name("requests") in _extra_names(extras, "zoo")  # rl_zoo3.enjoy imports it undeclared


def test_missing_extra_message_names_the_extra_and_passes_other_errors():
    error = ModuleNotFoundError("No module named 'ompl'", name="ompl")
    message = missing_extra_message(error, "plan --planner rrt")
    assert message == ("plan --planner rrt needs the 'ompl' extra (no module named 'ompl'): "
                       "pip install 'needlesim[ompl]'")
    assert missing_extra_message(ModuleNotFoundError("x", name="not_an_extra")) is None
    assert missing_extra_message(ValueError("torch")) is None
    with pytest.raises(MissingExtraError, match=r"needlesim\[train\]"):
        with requires_extra("load_policy('sac')"):
            raise ModuleNotFoundError("No module named 'torch.nn'", name="torch.nn")
    with pytest.raises(ModuleNotFoundError) as caught:
        with requires_extra("x"):
            import needlesim_no_such_module  # noqa: F401
    assert not isinstance(caught.value, MissingExtraError)


CORE_SESSION = textwrap.dedent("""
    import contextlib, io, sys
    EXTRAS = set(sys.argv[1].split(","))

    class NoExtras:  # a core install: no library of an extra can be imported
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in EXTRAS:
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)

    sys.meta_path.insert(0, NoExtras())
    import gymnasium as gym
    import numpy as np
    import needlesim
    from needlesim.cli import main

    env = gym.make(needlesim.ENV_ID)
    env.reset(seed=0)
    env.step(np.zeros(1, np.float32))
    assert main(["plan", "--scene", "default", "--planner", "fastrrt", "-q"]) == 0
    assert main(["clearance", "--scene", "default", "--point", "0", "0", "0"]) == 0
    for argv in (["plan", "--scene", "default", "--planner", "rrt"], ["plan", "--scene", "default", "--planner", "sac"]):
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            code = main(argv)
        print(code, err.getvalue().strip())
    from needlesim.training.sac import main as train
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = train(["--help"])
    print(code, err.getvalue().strip())
    try:
        needlesim.load_policy("sac")
    except ImportError as error:
        print(type(error).__name__, error)
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in EXTRAS)
    print("loaded", loaded)
""")


@pytest.mark.slow
def test_a_core_install_plans_and_names_the_extra_for_the_rest(tmp_path):
    result = subprocess.run([sys.executable, "-c", CORE_SESSION, ",".join(EXTRA_OF_MODULE)], cwd=tmp_path,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    lines = result.stdout.strip().splitlines()[-5:]
    rrt, sac, train, policy, loaded = lines
    assert rrt == ("2 needlesim plan: error: an OMPL planner needs the 'ompl' extra (no module named 'ompl'): "
                   "pip install 'needlesim[ompl]'"), rrt
    assert sac.startswith("2 needlesim plan: error: this command needs the 'train' extra"), sac
    assert train.startswith("2 error: this command needs the 'train' extra"), train
    assert policy.startswith("MissingExtraError load_policy('sac') needs the 'train' extra"), policy
    assert loaded == "loaded []", loaded
