"""Tiny end-to-end training runs on a toy scene: run folder, resume, Ctrl-C, seeds, space checks."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest
import yaml

from needlesim.synthetic import toy_scene
from needlesim.training import ddpg, ppo, sac
from needlesim.training.callbacks import checkpoint_path, list_checkpoints, replay_buffer_path
from needlesim.training.config import load_config
from needlesim.training.envs import make_env
from needlesim.training.loading import SpaceMismatchError, load_model

REPO = Path(__file__).resolve().parents[1]
MAINS = {"sac": sac.main, "ppo": ppo.main, "ddpg": ddpg.main}


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("scenes")
    train, test = folder / "train.npz", folder / "test.npz"
    toy_scene(seed=0).save(train)
    toy_scene(seed=1).save(test)
    return {"train": train, "test": test}


def tiny_args(algo: str, scenes: dict[str, Path], out: Path, steps: int = 300, *extra: str) -> list[str]:
    args = ["--scenes", str(scenes["train"]), "--eval-scenes", str(scenes["test"]), "--eval-starts", "2",
            "--timesteps", str(steps), "--n-envs", "2", "--checkpoint-freq", "100", "--no-progress",
            "--video-episodes", "0", "--out", str(out)]
    if algo == "ppo":
        args += ["--set", "n_steps=64"]
    else:
        args += ["--set", "learning_starts=50"]
    return args + list(extra)


@pytest.fixture(scope="module")
def sac_run(scenes: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "sac"
    args = tiny_args("sac", scenes, out)
    args[args.index("--video-episodes") + 1] = "1"
    assert sac.main(args) == 0
    return out


def check_run_folder(out: Path, algo: str, steps: int) -> None:
    for name in ("config.yaml", "model.zip", "summary.json", "evaluation.json", "evaluation.md", "progress_0.csv"):
        assert (out / name).is_file(), name
    assert list((out / "tb").glob("events.out.tfevents.*"))
    ckpts = [s for s, _ in list_checkpoints(out / "checkpoints")]
    assert ckpts[0] == 100 and ckpts[-1] == steps
    doc = yaml.safe_load((out / "config.yaml").read_text())
    assert doc["algo"] == algo and doc["seed"] == 0
    assert doc["env_config"]["observation"] == "goal"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["timesteps"] == steps and summary["status"] == "completed"
    assert len(summary["load_average"]) == 2 and min(summary["load_average"]) >= 0
    report = json.loads((out / "evaluation.json").read_text())
    for policy in ("trained", "random"):
        for key in ("success_rate", "collision_rate", "mean_path_length_mm", "mean_min_clearance_mm",
                    "mean_planning_time_s"):
            assert key in report[policy]
        assert report[policy]["episodes"] == 2
    assert "| success rate |" in (out / "evaluation.md").read_text()
    tags = (out / "progress_0.csv").read_text().splitlines()[0].split(",")
    for tag in ("needle/success_rate", "needle/collision_rate", "needle/mean_clearance_mm",
                "needle/ep_length", "needle/ep_reward"):
        assert tag in tags


def test_sac_run_folder_has_every_file(sac_run: Path) -> None:
    check_run_folder(sac_run, "sac", 300)
    assert replay_buffer_path(sac_run / "checkpoints", 300).is_file()
    assert not replay_buffer_path(sac_run / "checkpoints", 200).exists()  # only the newest buffer is kept
    assert list((sac_run / "videos").glob("*.mp4"))


@pytest.mark.parametrize("algo", ["ppo", "ddpg"])
def test_ppo_and_ddpg_run_folders(algo: str, scenes: dict[str, Path], tmp_path: Path) -> None:
    assert MAINS[algo](tiny_args(algo, scenes, tmp_path / algo)) == 0
    check_run_folder(tmp_path / algo, algo, 300 if algo == "ddpg" else 384)


def test_her_run(scenes: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "her"
    # HER runs on the Python envs: the paper config (the default sac_fast.yaml uses the vector env)
    assert sac.main(tiny_args("sac", scenes, out, 200, "--config", "paper", "--her")) == 0
    assert yaml.safe_load((out / "config.yaml").read_text())["hyperparameters"]["her"] is True
    env = make_env(load_config("sac", "paper", overrides=["her=true"]), [scenes["test"]])
    model = load_model(out / "model.zip", env)  # inference: no HER buffer
    obs, _ = env.reset(seed=0)
    assert env.action_space.contains(model.predict(obs, deterministic=True)[0])
    trainable = load_model(out / "model.zip", env, for_training=True)
    assert type(trainable.replay_buffer).__name__ == "HerReplayBuffer"


def test_resume_continues_with_the_replay_buffer(scenes: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert sac.main(tiny_args("sac", scenes, out, 200, "--no-eval")) == 0
    assert sac.main(["--resume", str(out), "--timesteps", "400", "--no-progress", "--no-eval"]) == 0
    assert json.loads((out / "summary.json").read_text())["timesteps"] == 400
    model = load_model(checkpoint_path(out / "checkpoints", 400), for_training=True)
    model.load_replay_buffer(replay_buffer_path(out / "checkpoints", 400))
    assert model.num_timesteps == 400
    assert model.replay_buffer.size() == 200  # 400 steps over 2 envs: nothing of the first 200 was lost
    assert list(out.glob("progress_200.csv"))


def test_resume_refuses_a_folder_without_a_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        sac.main(["--resume", str(tmp_path)])
    assert "--resume" in capsys.readouterr().err


def _buffer(out: Path, steps: int):
    model = load_model(checkpoint_path(out / "checkpoints", steps), for_training=True)
    model.load_replay_buffer(replay_buffer_path(out / "checkpoints", steps))
    return model


def test_same_seed_same_first_1000_steps(scenes: dict[str, Path], tmp_path: Path) -> None:
    runs = {}
    for name, seed in (("a", "0"), ("b", "0"), ("c", "1")):
        out = tmp_path / name
        args = tiny_args("sac", scenes, out, 1000, "--no-eval", "--seed", seed,
                         "--set", "policy_kwargs.net_arch=[32,32]", "--checkpoint-freq", "1000")
        assert sac.main(args) == 0
        runs[name] = _buffer(out, 1000)
    a, b, c = (runs[k].replay_buffer for k in "abc")
    n = a.size()
    assert n == 500
    for field in ("observations", "actions", "rewards", "dones"):
        np.testing.assert_array_equal(getattr(a, field)[:n], getattr(b, field)[:n])
    for pa, pb in zip(runs["a"].policy.parameters(), runs["b"].policy.parameters()):
        assert np.array_equal(pa.detach().numpy(), pb.detach().numpy())
    assert not np.array_equal(a.actions[:n], c.actions[:n])  # another seed, other steps


def test_ctrl_c_saves_a_checkpoint_and_exits_cleanly(scenes: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "interrupted"
    args = tiny_args("sac", scenes, out, 1_000_000, "--no-eval", "--checkpoint-freq", "1000000")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "training.sac", *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        csv = out / "progress_0.csv"
        deadline = time.monotonic() + 120
        while not (csv.is_file() and csv.stat().st_size > 0):  # a first log dump: training is running
            assert proc.poll() is None, proc.stdout.read()
            assert time.monotonic() < deadline, "training did not start"
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, output
    assert "Traceback" not in output
    assert "--resume" in output
    ckpts = list_checkpoints(out / "checkpoints")
    assert ckpts, output
    steps = ckpts[-1][0]
    assert replay_buffer_path(out / "checkpoints", steps).is_file()
    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"


def test_evaluate_command_on_a_saved_model(sac_run: Path, scenes: dict[str, Path], tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    from needlesim.training import evaluate

    out = tmp_path / "eval.json"
    assert evaluate.main([str(sac_run), "--eval-scenes", str(scenes["test"]), "--eval-starts", "2",
                          "--no-progress", "--json", str(out)]) == 0
    assert "| success rate |" in capsys.readouterr().out
    assert json.loads(out.read_text())["trained"]["episodes"] == 2
    with pytest.raises(SystemExit):
        evaluate.main([str(tmp_path)])
    assert "MODEL_DIR" in capsys.readouterr().err


def test_load_model_dir_builds_the_matching_env(sac_run: Path, scenes: dict[str, Path]) -> None:
    from needlesim.training.loading import load_model_dir

    model, env = load_model_dir(sac_run, [scenes["test"]])
    obs, _ = env.reset(seed=1)
    assert env.action_space.contains(model.predict(obs, deterministic=True)[0])


def test_load_model_reports_space_mismatch(sac_run: Path, scenes: dict[str, Path]) -> None:
    paper = load_config("sac", overrides=["observation=paper"])
    env = make_env(paper, [scenes["test"]])
    with pytest.raises(SpaceMismatchError, match=r"shape \(11,\).*\(7,\)"):
        load_model(sac_run / "model.zip", env)
    goal = make_env(load_config("sac"), [scenes["test"]])
    model = load_model(sac_run / "model.zip", goal)
    obs, _ = goal.reset(seed=0)
    assert goal.action_space.contains(model.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize(
    ("algo", "argv", "message"),
    [
        ("sac", ["--timesteps", "-5"], "--timesteps must be a positive integer"),
        ("sac", ["--n-envs", "0"], "--n-envs: 0 is out of range: must be an integer in [1, 256]"),
        ("sac", ["--scenes", "/nonexistent/scene.npz"], "--scenes: scene path /nonexistent/scene.npz does not exist"),
        ("sac", ["--set", "bogus_key=1"], "unknown option 'bogus_key' for SAC"),
        ("sac", ["--observation", "telepathy"], "--observation"),
        ("ppo", ["--her"], "unrecognized arguments: --her"),
        ("sac", ["--her"], "HER on the Python envs (SAC: --config paper --her)"),
    ],
)
def test_bad_flags_give_clear_errors(algo: str, argv: list[str], message: str, scenes: dict[str, Path],
                                     tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = [] if "--scenes" in argv else ["--scenes", str(scenes["train"])]
    with pytest.raises(SystemExit) as exc:
        MAINS[algo](base + ["--no-eval", "--out", str(tmp_path / "x"), *argv])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(("result", "message"), [
    (FileNotFoundError("cohort not generated"), "cannot get the cohort's 'train' split: cohort not generated"),
    ([], "the cohort's 'train' split is empty"),
])
def test_missing_cohort_is_reported(result, message: str, monkeypatch: pytest.MonkeyPatch,
                                    tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    def cohort_scene_paths(split: str, limit: int | None = None):
        if isinstance(result, Exception):
            raise result
        return result

    fake = types.ModuleType("needlesim.anatomy.cohort")
    fake.cohort_scene_paths = cohort_scene_paths
    monkeypatch.setitem(sys.modules, "needlesim.anatomy.cohort", fake)
    with pytest.raises(SystemExit):
        sac.main(["--no-eval", "--out", str(tmp_path / "x")])
    assert message in capsys.readouterr().err
