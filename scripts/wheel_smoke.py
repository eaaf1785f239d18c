"""The Python half of the wheel smoke test (scripts/wheel_smoke.sh runs it in the fresh venv).

    python scripts/wheel_smoke.py SCENE.npz
    python scripts/wheel_smoke.py --core      # a venv holding the wheel without extras

``--core`` checks a core install: torch, MuJoCo, OMPL and the other extras' libraries cannot
be imported, and prints what the issue's targets measure (site-packages size < 400 MB, the
first gym.make in a fresh process < 3 s): the size of what pip installed and the number of
distributions, and the CPU and wall time of ``import needlesim; gym.make(ID); reset`` in three
fresh processes (the best of each). Run without ``--core`` after the extras are installed, it
prints the same time for the full install beside it (the baseline of the same run).

Without it, checks that needlesim is imported from the installed wheel (not a source tree), that its
package data is there, and that gym.make works with and without scenes and with keywords, that
a shipped model predicts through needlesim.load_policy, and that one frame renders.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import os
import resource
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

FIRST_MAKE = ("import time; began = time.perf_counter(); import gymnasium as gym, needlesim; "
              "env = gym.make(needlesim.ENV_ID); env.reset(seed=0); print(time.perf_counter() - began)")


VENV_SEED = {"pip", "setuptools", "wheel"}
"""Distributions every fresh venv holds before anything is installed (not part of the install)."""


def folder_size(folder: Path) -> int:
    """Bytes of the files under ``folder`` (links not followed)."""
    return sum(entry.stat().st_size for entry in folder.rglob("*") if entry.is_file() and not entry.is_symlink())


def installed_size() -> tuple[int, list[str]]:
    """(bytes, names): the files pip installed (each distribution's RECORD, byte-compiled files
    included) of every distribution but the venv's own :data:`VENV_SEED`."""
    size, names = 0, []
    for dist in importlib.metadata.distributions():
        name = dist.metadata["Name"].lower()
        if name in VENV_SEED:
            continue
        names.append(name)
        for file in dist.files or ():
            path = Path(dist.locate_file(file))
            if path.is_file():
                size += path.stat().st_size
    return size, sorted(names)


def first_make() -> tuple[float, float, float]:
    """(wall s, CPU s, s from the import on) of ``import needlesim; gym.make(ID); reset`` in a
    fresh process. CPU time (user + system) is what a quiet machine's wall time comes to; on a
    loaded machine the wall time is longer."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    began = time.perf_counter()
    inner = float(subprocess.run([sys.executable, "-c", FIRST_MAKE], check=True, capture_output=True,
                                 text=True).stdout)
    wall = time.perf_counter() - began
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, inner


def core() -> None:
    """The core install's checks and measurements (see the module docstring)."""
    from needlesim.extras import EXTRA_OF_MODULE

    present = sorted(name for name in EXTRA_OF_MODULE if importlib.util.find_spec(name) is not None)
    assert not present, f"a core install holds the extras' libraries {present}"
    size, names = installed_size()
    site = Path(sysconfig.get_paths()["purelib"])
    print(f"core install: {len(names)} distributions, {size / 1e6:.0f} MB installed "
          f"({folder_size(site) / 1e6:.0f} MB in site-packages with the venv's own pip and setuptools)")
    print(f"core install: {', '.join(names)}")
    runs = [first_make() for _ in range(3)]
    wall, cpu, inner = (min(values) for values in zip(*runs))
    print(f"core install: first gym.make + reset in a fresh process: {cpu:.2f} s CPU (best of 3), {wall:.2f} s wall "
          f"({inner:.2f} s from the import on; load average {os.getloadavg()[0]:.1f})")
    assert size < 400e6, f"the core install takes {size / 1e6:.0f} MB (target < 400 MB)"


def main(scene: str) -> None:
    import gymnasium as gym
    import numpy as np

    import needlesim
    from needlesim.data import default_scene_path, scenes_dir, shipped_models

    wall, cpu, inner = (min(values) for values in zip(*(first_make() for _ in range(3))))
    size, names = installed_size()
    print(f"full install (needlesim[all]): {len(names)} distributions, {size / 1e6:.0f} MB installed; first gym.make + "
          f"reset {cpu:.2f} s CPU, {wall:.2f} s wall (best of 3; load average {os.getloadavg()[0]:.1f})")

    location = Path(needlesim.__file__).resolve()
    assert "site-packages" in location.parts, f"needlesim imported from {location}, not from the installed wheel"
    assert (scenes_dir() / "cohort.json").is_file() and (scenes_dir() / "template").is_dir()
    assert shipped_models() == ["ddpg", "ppo", "sac"], shipped_models()
    print(f"needlesim {needlesim.__version__} from {location.parent}; default scene "
          f"{default_scene_path().stat().st_size / 1e6:.2f} MB")

    began = time.perf_counter()
    env = gym.make(needlesim.ENV_ID)
    obs, _ = env.reset(seed=0)
    print(f"gym.make(ID) + reset on the shipped scene: {time.perf_counter() - began:.2f} s, obs {obs.shape}")
    env = gym.make(needlesim.ENV_ID, scenes=scene, observation="goal", action_mode="increment")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (11,) and env.unwrapped.config.max_steps == 30  # episodes end by themselves
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        steps += 1
    assert steps <= 30 and not truncated and info["termination"] is not None
    print(f"episode on {Path(scene).name}: {steps} steps, {info['termination']}")

    model, env = needlesim.load_policy("sac", scenes=scene)
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert action in env.action_space
    print(f"load_policy('sac').predict -> {action}")

    env = gym.make(needlesim.ENV_ID, scenes=scene, render_mode="rgb_array", render_width=160, render_height=120)
    env.reset(seed=0)
    env.step(np.zeros(1, np.float32))
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()
    print(f"rendered one frame {frame.shape}, mean {frame.mean():.1f}")


if __name__ == "__main__":
    core() if sys.argv[1] == "--core" else main(sys.argv[1])
