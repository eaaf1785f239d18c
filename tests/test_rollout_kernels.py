"""The compiled policy rollout gives the numpy rollout's episodes: actions, poses, terminations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from corridor_scenes import SHAPE, START, corridor_scene
from needlesim.data import default_scene_path
from needlesim.env import EnvConfig, NeedleSteeringEnv
from needlesim.kinematics import INSERTION_QUATERNION, rotation_matrix
from needlesim.planners import make_planner
from needlesim.planners.policy import _torch_threads
from needlesim.planners.rollout import NumpyActor, rollout, rollout_path
from needlesim.planners.rollout_kernels import load_rollout_kernel
from needlesim.scene import Scene
from needlesim.synthetic import box_labels

pytestmark = pytest.mark.skipif(load_rollout_kernel() is None, reason="numba (the 'fast' extra) is not installed")


@pytest.fixture(scope="module")
def sac():
    """The shipped SAC policy planner (goal observations, increment actions)."""
    return make_planner("sac-sampled", oracle=False)


@pytest.fixture(scope="module")
def corridor() -> Scene:
    """A ventricle slab across the corridor, off the straight line: needles hit it, pass it or reach."""
    return corridor_scene(box_labels(SHAPE, (20, 20, 50), (32, 40, 56), 1))


@pytest.fixture(scope="module")
def default_scene() -> Scene:
    return Scene.load(default_scene_path())


def _setup(planner, scene: Scene):
    context = planner._batch_context(scene, np.asarray(scene.landmarks["target"], dtype=np.float64))
    return [context], planner._bank([context])


def _both(contexts, bank, config, actor, starts, explore=None, seed=3, scene_of=None, **kwargs):
    """(numpy records, compiled records) of the same rollout, and the generator's next draw after each."""
    out = []
    for compiled in (False, True):
        rng = np.random.default_rng(seed)
        with _torch_threads(1):  # the policy planners' BLAS threads (a 2-thread product sums in another order)
            owners = np.zeros(len(starts), dtype=np.int64) if scene_of is None else scene_of
            records, _ = rollout(contexts, owners, starts, config, actor, bank,
                                 explore=explore, rng=rng, compiled=compiled, **kwargs)
        out.append((records, rng.random()))
    (numpy_records, numpy_next), (compiled_records, compiled_next) = out
    assert compiled_next == numpy_next  # the generator is left where the numpy path leaves it
    # The kernel multiplies the numpy path's row batches with BLAS: the episodes agree to
    # ~1e-14 here. In closed loop a last-bit difference of the float32 actor (another BLAS
    # build) would grow along the episode, hence the per-step check of _check_steps too.
    for a, b in zip(numpy_records, compiled_records):
        assert b["termination"] == a["termination"]
        assert len(b["rolls"]) == len(a["rolls"])
        np.testing.assert_allclose(b["actions"], a["actions"], atol=1e-5)
        np.testing.assert_allclose(b["rolls"], a["rolls"], atol=1e-5 * np.pi)
        np.testing.assert_allclose(b["poses"], a["poses"], atol=1e-5)
        np.testing.assert_allclose(b["clearances"], a["clearances"], atol=1e-5)
    deterministic = np.ones(len(starts), dtype=bool) if explore is None else ~np.asarray(explore)
    if "first_actions" not in kwargs and scene_of is None:
        _check_steps(contexts, bank, config, actor, compiled_records, deterministic, kwargs)
    return numpy_records, compiled_records


def _check_steps(contexts, bank, config, actor, records, deterministic, kwargs) -> None:
    """Each compiled deterministic action equals the numpy actor's at the compiled episode's
    own state (the environment's observation of it), to float32 rounding."""
    from needlesim.env.vector import NeedleBatch

    for j in np.nonzero(deterministic)[0]:
        record = records[j]
        n = len(record["actions"])
        batch = NeedleBatch(contexts, config, n, exact_fractions=False, bank=bank)
        given = kwargs.get("state")
        starts = record["poses"][0, :3] if given is None else given["start_position"][j]
        quaternion = (kwargs.get("quaternions")[j] if kwargs.get("quaternions") is not None
                      else np.asarray(INSERTION_QUATERNION)) if given is None else given["start_quaternion"][j]
        depth0 = 0.0 if given is None else given["depth"][j]
        bevel0 = 0.0 if given is None else given["bevel"][j]
        state = {"quaternion": record["poses"][:n, 3:],
                 "bevel": np.concatenate([[bevel0], record["bevels"][:n - 1]]),
                 "depth": depth0 + config.step_length * np.arange(n), "last_action": np.zeros(n),
                 "start_position": np.tile(starts, (n, 1)), "start_quaternion": np.tile(quaternion, (n, 1))}
        batch.place(np.arange(n), np.zeros(n, dtype=np.int64), record["poses"][:n, :3], state=state)
        np.testing.assert_allclose(record["actions"], actor(batch.observe())[:, 0], atol=2e-6)


def _corridor_starts(n: int) -> np.ndarray:
    return START + np.random.default_rng(1).uniform(-6.0, 6.0, (n, 3)) * np.array([1.0, 1.0, 0.3])


def test_deterministic_and_sampled_rollouts_match_on_the_corridor(sac, corridor: Scene) -> None:
    contexts, bank = _setup(sac, corridor)
    assert rollout_path(sac.env_config, sac._actor, contexts) == "compiled"
    starts = _corridor_starts(24)
    explore = np.arange(24) % 3 != 0
    records, _ = _both(contexts, bank, sac.env_config, sac._actor, starts, explore)
    assert {1, 2} <= {r["termination"] for r in records}  # reached and obstacle episodes both compared
    actor = NumpyActor(sac._model, temperature=4.0)  # wide samples: more varied episodes
    records, _ = _both(contexts, bank, sac.env_config, actor, starts, np.ones(24, dtype=bool), seed=11)
    assert len({r["termination"] for r in records}) >= 2


def test_rollouts_match_on_the_default_scene(sac, default_scene: Scene) -> None:
    contexts, bank = _setup(sac, default_scene)
    env = NeedleSteeringEnv(scenes=[default_scene], config=dataclasses.replace(sac.env_config, start_filter="any"))
    starts = env.sample_starts(0, np.random.default_rng(2), 12)
    records, _ = _both(contexts, bank, sac.env_config, sac._actor, starts, np.arange(12) >= 6)
    assert sum(len(r["rolls"]) for r in records) > 12  # several steps per episode


def test_needles_on_several_scenes_match(sac, corridor: Scene, default_scene: Scene) -> None:
    """One batch over two scenes (a multi-scene grid bank: one shared buffer of grids)."""
    first, _ = _setup(sac, corridor)
    second, _ = _setup(sac, default_scene)
    contexts = first + second
    env = NeedleSteeringEnv(scenes=[default_scene], config=dataclasses.replace(sac.env_config, start_filter="any"))
    starts = np.concatenate([_corridor_starts(6), env.sample_starts(0, np.random.default_rng(4), 6)])
    owners = np.repeat([0, 1], 6)
    records, _ = _both(contexts, sac._bank(contexts), sac.env_config, sac._actor, starts, np.arange(12) % 2 == 1,
                       scene_of=owners)
    assert all(len(r["rolls"]) >= 1 for r in records)


def test_tilted_starts_and_continued_episodes_match(sac, corridor: Scene) -> None:
    contexts, bank = _setup(sac, corridor)
    starts = _corridor_starts(8)
    angle = np.deg2rad(np.linspace(-15.0, 15.0, 8))
    tilt = np.stack([np.sin(angle / 2), np.zeros(8), np.zeros(8), np.cos(angle / 2)], axis=1)
    ins = np.asarray(INSERTION_QUATERNION)  # start quaternion = tilt * insertion (scalar-last products)
    quaternions = np.stack([_product(q, ins) for q in tilt])
    assert not np.allclose(rotation_matrix(quaternions[0]), rotation_matrix(ins))
    records, _ = _both(contexts, bank, sac.env_config, sac._actor, starts, np.arange(8) % 2 == 1,
                       quaternions=quaternions)
    # continue the episodes from their third state with given first actions (the search's dives)
    live = [j for j, r in enumerate(records) if len(r["rolls"]) > 3]
    assert live
    k = 3
    state = {"quaternion": np.stack([records[j]["poses"][k, 3:] for j in live]),
             "bevel": np.array([records[j]["bevels"][k - 1] for j in live]),
             "depth": np.full(len(live), k * sac.env_config.step_length),
             "last_action": np.array([records[j]["actions"][k - 1] for j in live]),
             "start_position": starts[live], "start_quaternion": quaternions[live]}
    _both(contexts, bank, sac.env_config, sac._actor, np.stack([records[j]["poses"][k, :3] for j in live]),
          state=state, first_actions=np.linspace(-0.9, 0.9, len(live)).reshape(-1, 1))


def _product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Scalar-last quaternion product ``a * b``."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


@pytest.mark.parametrize("algo", ["ppo", "ddpg"])
def test_other_actor_kinds_match(algo: str, sac, corridor: Scene) -> None:
    """PPO (tanh layers, a constant log std) and DDPG (a tanh output, fixed noise) actors."""
    from stable_baselines3 import DDPG, PPO

    env = NeedleSteeringEnv(scenes=[corridor], config=sac.env_config)
    model = {"ppo": PPO, "ddpg": DDPG}[algo]("MlpPolicy", env, seed=1, device="cpu",
                                              policy_kwargs={"net_arch": [32, 16]})
    actor = NumpyActor(model, noise_std=0.3)
    contexts, bank = _setup(sac, corridor)
    assert rollout_path(sac.env_config, actor, contexts) == "compiled"
    _both(contexts, bank, sac.env_config, actor, _corridor_starts(10), np.arange(10) % 2 == 0)


def test_other_observations_run_in_numpy_and_say_so(sac, corridor: Scene) -> None:
    contexts, _ = _setup(sac, corridor)
    path = rollout_path(EnvConfig(observation="sensing"), sac._actor, contexts)
    assert path.startswith("numpy (observation 'sensing'")
    assert rollout_path(sac.env_config, lambda obs: np.zeros((len(obs), 1)), contexts).startswith("numpy (")


def test_policy_planners_report_the_compiled_path(corridor: Scene) -> None:
    plan = make_planner("sac", oracle=False).plan(corridor, START)
    assert plan.info["rollout_path"] == "compiled" and plan.info["validation"]["valid"] is not None
    search = make_planner("sac-search", oracle=False, time_limit=0.5).plan(corridor, START)
    assert search.info["rollout_path"] == "compiled"
    first = search.info["first_solution_time"]
    assert first is None or first <= search.computation_time + 1e-12


def test_planners_plan_the_same_compiled_or_in_numpy(corridor: Scene, monkeypatch: pytest.MonkeyPatch) -> None:
    """<algo>, <algo>-sampled and <algo>-search return the same plans on either path."""
    import needlesim.planners.rollout_kernels as kernels

    starts = list(_corridor_starts(4))
    names = {"sac": {}, "sac-sampled": {}, "sac-search": {"time_limit": 0.5, "fallback": "none"}}
    compiled = {name: make_planner(name, oracle=False, **options).plan_many(corridor, starts)
                for name, options in names.items()}
    single = [make_planner("sac", oracle=False).plan(corridor, start) for start in starts]
    monkeypatch.setattr(kernels, "load_rollout_kernel", lambda: None)
    environment = make_planner("sac", oracle=False)
    for fast, start in zip(single, starts):  # plan(): the compiled batch against the env with SB3's predict
        slow = environment.plan(corridor, start)
        assert fast.info["rollout_path"] == "compiled"
        assert slow.info["rollout_path"] == "environment (not compiled: numba is not available)"
        assert fast.status == slow.status and len(fast.rolls) == len(slow.rolls)
        np.testing.assert_allclose(fast.poses, slow.poses, atol=1e-5)
    for name, options in names.items():
        for fast, slow in zip(compiled[name], make_planner(name, oracle=False, **options).plan_many(corridor, starts)):
            assert fast.info["rollout_path"] == "compiled"
            assert slow.info["rollout_path"] == "numpy (numba is not available)"
            assert fast.status == slow.status and fast.reached_target == slow.reached_target
            np.testing.assert_allclose(fast.poses, slow.poses, atol=1e-6)
            if name == "sac-search" and fast.reached_target:
                assert fast.info["first_solution_time"] <= fast.computation_time
    assert any(p.reached_target for plans in compiled.values() for p in plans)
