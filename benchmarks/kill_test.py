"""Kill test: SIGKILL training, evaluation and render at random moments, then resume.

For each target an uninterrupted reference run is timed first; then, at each of ``--points``
moments drawn uniformly over the reference's duration, a fresh run is started in its own
session, SIGKILLed, checked for surviving children (any process left in its session: pool
workers, the multiprocessing resource tracker, ffmpeg), and resumed by re-running the same
command (``--resume`` for training). A kill point counts as resumed when the resumed run
exits 0 and its outputs equal the reference's:

- training (SAC, toy scene): the run reaches its total steps, the newest checkpoint set is
  complete, and its replay buffer holds exactly total / n_envs transitions (nothing lost,
  nothing duplicated);
- evaluation (``needlesim evaluate``, straight planner, 2 scenes x 4 starts, 2 pool
  workers): ``plans.csv`` has the reference's rows (timing columns aside), each key once,
  and one plan JSON per row;
- render (``needlesim render`` of a saved plan to MP4): the video exists with the expected
  frame count.

In every case no temporary file may be left in the output folder after the resume.

    python benchmarks/kill_test.py --points 10            # the documented run (docs/reliability.md)
    python benchmarks/kill_test.py --points 1 --quick --json out.json   # what tests/test_kill.py runs

Prints one line per kill point and a summary per target; ``--json`` also writes the counts.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
PYTHON = sys.executable
TARGETS = ("training", "evaluation", "render")
RETRIES = 5
"""Kill moments drawn again (earlier) when the run had already ended."""
SURVIVOR_GRACE_S = 15.0
"""A child still alive this long after its parent's SIGKILL counts as a survivor (a pool
worker killed while still importing ends when its initializer runs: about a second later on
a quiet machine, and with a fixed 2 s wait "3 surviving children" were reported twice at load
4-6 by runs that passed alone). The session is polled, so a clean kill costs no wait."""


@dataclass
class KillPoint:
    """The outcome of one kill: when, what survived the parent, whether the resume completed."""

    target: str
    kill_after_s: float
    exited_before_kill: bool
    survivors: int
    resumed: bool
    problem: str = ""


@dataclass
class TargetSummary:
    target: str
    reference_s: float
    points: list[KillPoint] = field(default_factory=list)

    def line(self) -> str:
        resumed = sum(p.resumed for p in self.points)
        survivors = sum(p.survivors for p in self.points)
        early = sum(p.exited_before_kill for p in self.points)
        return (f"{self.target}: {len(self.points)} kill points over a {self.reference_s:.1f} s reference run, "
                f"{resumed}/{len(self.points)} resumed to the reference result, {survivors} surviving child "
                f"process(es), {early} run(s) had finished before the kill")


def environment() -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(REPO), MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl",
               OMP_NUM_THREADS="1", TQDM_DISABLE="1")
    return env


def session_members(session: int) -> list[int]:
    """Live (non-zombie) processes whose session id is ``session``."""
    members = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[3]) == session and fields[0] != "Z":
            members.append(int(entry.name))
    return members


def run(command: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run(command, cwd=cwd, env=environment(), capture_output=True, text=True, timeout=timeout)


def kill_at(command: list[str], cwd: Path, delay: float) -> tuple[bool, int]:
    """Start ``command`` in a new session, SIGKILL it after ``delay`` s; return (it had already
    exited, processes of its session alive :data:`SURVIVOR_GRACE_S` after the kill)."""
    process = subprocess.Popen(command, cwd=cwd, env=environment(), stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        process.wait(timeout=delay)
        return True, 0
    except subprocess.TimeoutExpired:
        pass
    process.send_signal(signal.SIGKILL)
    process.wait()
    # Children that die with the parent (PR_SET_PDEATHSIG) get SIGKILL at once but, on a
    # loaded machine, may not be scheduled to exit for a while: wait for them up to the
    # grace period; whatever is still alive then survived the kill.
    deadline = time.monotonic() + SURVIVOR_GRACE_S
    survivors = session_members(process.pid)
    while survivors and time.monotonic() < deadline:
        time.sleep(0.1)
        survivors = session_members(process.pid)
    for pid in survivors:  # do not leave them running on the shared machine
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return False, len(survivors)


def temporaries(folder: Path) -> list[Path]:
    """Temporary files (needlesim.atomic's ``.name.<pid>-<hex>.tmp*`` and checkpoint staging
    folders) anywhere under ``folder``."""
    return [p for p in folder.rglob(".*") if ".tmp" in p.name or p.name.startswith(".step_")]


# ---------------------------------------------------------------------------- targets
class Target:
    """A command to kill and a check of its resumed output against the reference."""

    name = ""

    def __init__(self, work: Path, quick: bool = False) -> None:
        self.work = work
        self.quick = quick

    def command(self, out: Path) -> list[str]:
        raise NotImplementedError

    def resume_command(self, out: Path) -> list[str]:
        return self.command(out)

    def needs_resume(self, out: Path) -> bool:
        """Whether the killed run left work to do (re-running is always safe for commands that
        skip what is done)."""
        return True

    def check(self, out: Path, reference: Path) -> str:
        """Empty when the resumed output in ``out`` matches ``reference``; else what differs."""
        raise NotImplementedError


def toy_scenes(work: Path) -> list[Path]:
    from needlesim.synthetic import toy_scene

    paths = []
    for seed in (0, 1):
        path = work / "scenes" / f"toy{seed}.npz"
        if not path.exists():
            toy_scene(seed=seed).save(path)
        paths.append(path)
    return paths


class Training(Target):
    name = "training"
    n_envs = 2

    @property
    def steps(self) -> int:
        return 200 if self.quick else 600

    def command(self, out: Path) -> list[str]:
        scene = toy_scenes(self.work)[0]
        return [PYTHON, "-m", "training.sac", "--scenes", str(scene), "--no-eval", "--timesteps", str(self.steps),
                "--n-envs", str(self.n_envs), "--checkpoint-freq", "50" if self.quick else "100", "--no-progress", "--video-episodes", "0",
                "--set", "learning_starts=50", "--set", "policy_kwargs.net_arch=[32,32]", "--out", str(out)]

    def resume_command(self, out: Path) -> list[str]:
        if not (out / "config.yaml").is_file():  # killed before the run folder existed: start again
            return self.command(out)
        return [PYTHON, "-m", "training.sac", "--resume", str(out), "--no-progress", "--no-eval"]

    def needs_resume(self, out: Path) -> bool:
        """A run killed while exiting after its summary is complete; ``--resume`` would refuse it."""
        from needlesim.training.core import run_completed

        return not run_completed(out)

    def check(self, out: Path, reference: Path) -> str:
        from needlesim.training.callbacks import newest_complete
        from needlesim.training.loading import load_model

        summary = json.loads((out / "summary.json").read_text())
        if summary.get("timesteps") != self.steps or summary.get("status") != "completed":
            return f"summary says {summary.get('timesteps')} steps, {summary.get('status')}"
        newest = newest_complete(out / "checkpoints", needs_buffer=True, needs_vecnormalize=False)
        if newest is None or newest.steps != self.steps:
            return f"newest complete checkpoint: {newest}"
        model = load_model(newest.model, algo="sac", device="cpu", for_training=True)
        model.load_replay_buffer(newest.replay_buffer)
        expected = self.steps // self.n_envs
        if model.replay_buffer.size() != expected:
            return f"replay buffer holds {model.replay_buffer.size()} transitions, expected {expected}"
        return ""


class Evaluation(Target):
    name = "evaluation"

    def command(self, out: Path) -> list[str]:
        scenes = [str(p) for p in toy_scenes(self.work)]
        return [PYTHON, "-m", "needlesim", "evaluate", "--planners", "straight", "--scenes", *scenes,
                "--starts-per-scene", "2" if self.quick else "4", "--workers", "2", "--no-progress", "--out", str(out)]

    def check(self, out: Path, reference: Path) -> str:
        from needlesim.evaluation.runner import KEY_COLUMNS, ResultStore, comparable_rows

        rows = ResultStore(out / "plans.csv").load()
        expected = ResultStore(reference / "plans.csv").load()
        if rows[KEY_COLUMNS].duplicated().any():
            return "duplicated rows"
        if len(rows) != len(expected):
            return f"{len(rows)} rows, expected {len(expected)}"
        drop = ["error"]
        if not comparable_rows(rows).drop(columns=drop).equals(comparable_rows(expected).drop(columns=drop)):
            return "rows differ from the reference run"
        plans = list((out / "plans").rglob("*.json"))
        if len(plans) != len(rows):
            return f"{len(plans)} plan files for {len(rows)} rows"
        return ""


class Render(Target):
    name = "render"

    @property
    def orbit_frames(self) -> int:
        return 12 if self.quick else 40

    def plan(self) -> Path:
        path = self.work / "plan.json"
        if not path.exists():
            import numpy as np

            from needlesim.planners import make_planner
            from needlesim.scene import Scene

            scene = Scene.load(toy_scenes(self.work)[0])
            make_planner("straight").plan(scene, np.array([32.0, 32.0, 60.0])).save_json(path)
        return path

    def command(self, out: Path) -> list[str]:
        return [PYTHON, "-m", "needlesim", "render", "--scene", str(toy_scenes(self.work)[0]), "--plan",
                str(self.plan()), "--width", "320", "--height", "240", "--orbit-frames", str(self.orbit_frames),
                "--hold", "0", "--out", str(out / "video.mp4")]  # no held final frame: frames = steps + 1 + orbit

    def check(self, out: Path, reference: Path) -> str:
        from needlesim.plan import Plan

        video = out / "video.mp4"
        if not video.is_file():
            return "no video"
        frames = _count_frames(video)
        expected = Plan.load_json(self.plan()).n_steps + 1 + self.orbit_frames
        if frames != expected:
            return f"video has {frames} frames, expected {expected}"
        return ""


def _count_frames(video: Path) -> int:
    import imageio.v2 as imageio

    with imageio.get_reader(video, format="FFMPEG") as reader:
        return sum(1 for _ in reader)


TARGET_CLASSES: dict[str, Callable[..., Target]] = {"training": Training, "evaluation": Evaluation,
                                                         "render": Render}


def measure(target: Target, points: int, rng: random.Random) -> TargetSummary:
    reference = target.work / f"{target.name}-reference"
    started = time.perf_counter()
    result = run(target.command(reference), target.work)
    elapsed = time.perf_counter() - started
    if result.returncode != 0:
        raise RuntimeError(f"{target.name} reference run failed:\n{result.stderr[-3000:]}")
    summary = TargetSummary(target.name, elapsed)
    for index in range(points):
        out = target.work / f"{target.name}-kill{index:02d}"
        upper = elapsed
        for _ in range(RETRIES):  # a run faster than the reference ended before its kill: draw again, earlier
            delay = rng.uniform(0.05, upper)
            early, survivors = kill_at(target.command(out), target.work, delay)
            if not early:
                break
            shutil.rmtree(out, ignore_errors=True)
            upper = delay
        point = KillPoint(target.name, round(delay, 2), early, survivors, resumed=False)
        resumed = run(target.resume_command(out), target.work) if target.needs_resume(out) else None
        if resumed is not None and resumed.returncode != 0:
            point.problem = f"resume exited {resumed.returncode}: {resumed.stderr.strip().splitlines()[-1:]}"
        else:
            point.problem = target.check(out, reference)
            left = temporaries(out)
            if not point.problem and left:
                point.problem = f"temporary files left: {[str(p.relative_to(out)) for p in left]}"
            point.resumed = not point.problem
        summary.points.append(point)
        print(f"  {target.name} kill {index + 1}/{points} at {delay:.2f} s: survivors {survivors}, "
              f"{'resumed' if point.resumed else 'FAILED: ' + point.problem}"
              f"{' (had finished)' if early else ''}", flush=True)
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--points", type=int, default=10, help="kill points per target (default 10)")
    parser.add_argument("--targets", nargs="+", default=list(TARGETS), choices=TARGETS)
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument("--quick", action="store_true",
                        help="smaller runs (200 training steps, 2 starts per scene, 12 orbit frames) for the test suite")
    args = parser.parse_args(argv)
    if args.points < 1:
        parser.error("--points must be >= 1")
    rng = random.Random(args.seed)
    summaries = []
    with tempfile.TemporaryDirectory(prefix="needlesim-kill-") as folder:
        for name in args.targets:
            summaries.append(measure(TARGET_CLASSES[name](Path(folder), args.quick), args.points, rng))
    for summary in summaries:
        print(summary.line())
    if args.json is not None:
        args.json.write_text(json.dumps([{**asdict(s), "line": s.line()} for s in summaries], indent=1))
    ok = all(p.resumed and p.survivors == 0 for s in summaries for p in s.points)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
