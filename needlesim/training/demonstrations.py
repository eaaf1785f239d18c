"""Demonstrations from the sampling planners, and how a policy learns from them (issue 23).

``fastrrt`` / ``aorrt`` (:mod:`needlesim.planners.sampling`) solve most open training problems in
milliseconds. :func:`generate_demonstrations` draws starts on the TRAINING scenes exactly as the
training episodes draw them (the env's ``sample_starts``: start region, start filter), plans each
with the sampling planner, and replays every solved plan's rolls through the environment itself,
so each stored transition ``(obs, action, reward, next_obs, done)`` is in the env's observation and
action spaces and its reward is the paper's reward (whatever reward config the env has). A plan
whose replay does not end at the target (it never happened in the runs measured here: the env and
the planner share the kinematics and the exact swept collision test) is dropped and counted.

What the trainer does with them (:func:`apply_demonstrations`, before ``learn``; config key
``demonstrations`` of a training YAML, :class:`DemoConfig`):

1. **Behaviour cloning** of the actor (``bc_steps`` Adam steps on mini-batches of demonstrations):
   SAC and PPO maximise the log-likelihood of the demonstrated action under the policy's
   distribution (SAC's squashed Gaussian, PPO's Gaussian), DDPG regresses its deterministic
   actor on the actions (mean squared error) and copies the result into its target actor.
2. **Replay-buffer seeding** (SAC, DDPG; DDPGfD / RLPD style): every demonstration transition is
   added to the replay buffer, where it stays for the run (the buffer holds 1e6), so the critic
   learns from the planner's successes from the first update.
3. **Reward statistics**: with reward normalisation (VecNormalize, rewards only) the running
   return statistics are warmed with the demonstrations' discounted returns, so the first
   updates see rewards on the scale the run will settle on rather than the raw 1e4 target reward.
4. **Critic warm-up** (``critic_steps``, SAC and DDPG): that many TD updates of the critic on the
   seeded buffer, the cloned actor held fixed, before the first environment step.

Then the algorithm fine-tunes with the paper's reward as usual. Nothing here touches the test
split: the scenes are the training run's ``train_scenes``.
"""

from __future__ import annotations

import io
import json
import logging
import math
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from stable_baselines3 import DDPG, PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import VecNormalize

from tqdm.auto import tqdm

from needlesim.atomic import atomic_write_bytes
from needlesim.env import NeedleSteeringEnv
from needlesim.planners.sampling import SAMPLING_ALGORITHMS, SamplingConfig, SamplingPlanner


log = logging.getLogger(__name__)

__all__ = [
    "DemoConfig",
    "DemoReplayBuffer",
    "Demonstrations",
    "apply_demonstrations",
    "behaviour_clone",
    "generate_demonstrations",
    "plan_actions",
    "reobserve",
    "seed_replay_buffer",
    "warm_up_critic",
    "warm_reward_statistics",
]


@dataclass(frozen=True)
class DemoConfig:
    """How demonstrations are made and used (the ``demonstrations`` mapping of a training YAML).

    Attributes:
        planner: the sampling planner that demonstrates, ``"fastrrt"`` or ``"aorrt"``.
        starts_per_scene: start points drawn per training scene (the env's ``sample_starts``).
        time_limit: the planner's time limit per problem, s.
        seed: seed of the start draws and the planner (independent of the run's seed).
        bc_steps: behaviour-cloning gradient steps of the actor (0: none).
        bc_batch_size: mini-batch of the cloning steps.
        bc_learning_rate: Adam learning rate of the cloning steps.
        seed_buffer: add the transitions to the replay buffer (SAC, DDPG).
        critic_steps: TD updates of the critic on the seeded buffer, actor fixed, before the
            first environment step (SAC, DDPG; 0: none; :func:`warm_up_critic`).
        demo_fraction: 0: the transitions are added to the replay buffer like any other (their
            share of a batch falls as the buffer fills); in (0, 1): they are kept apart in a
            :class:`DemoReplayBuffer` and make up this fraction of every sampled batch (RLPD's
            symmetric sampling is 0.5).
    """

    planner: str = "fastrrt"
    starts_per_scene: int = 64
    time_limit: float = 1.0
    seed: int = 0
    bc_steps: int = 0
    bc_batch_size: int = 256
    bc_learning_rate: float = 1e-3
    seed_buffer: bool = True
    critic_steps: int = 0
    demo_fraction: float = 0.0

    def __post_init__(self) -> None:
        if self.planner not in SAMPLING_ALGORITHMS:
            raise ValueError(f"demonstrations.planner must be one of {SAMPLING_ALGORITHMS}, got {self.planner!r}")
        for name in ("starts_per_scene", "bc_batch_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"demonstrations.{name} must be an integer >= 1, got {value!r}")
        for name in ("seed", "bc_steps", "critic_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"demonstrations.{name} must be an integer >= 0, got {value!r}")
        for name in ("time_limit", "bc_learning_rate"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"demonstrations.{name} must be a finite number > 0, got {value!r}")
        if isinstance(self.demo_fraction, bool) or not isinstance(self.demo_fraction, (int, float)) \
                or not 0.0 <= self.demo_fraction < 1.0:
            raise ValueError(f"demonstrations.demo_fraction must be in [0, 1), got {self.demo_fraction!r}")
        if not isinstance(self.seed_buffer, bool):
            raise ValueError(f"demonstrations.seed_buffer must be true or false, got {self.seed_buffer!r}")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> "DemoConfig":
        """Build from a YAML mapping; unknown keys are refused with the list of known ones."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"demonstrations: unknown keys {unknown}; known: {sorted(known)}")
        return cls(**dict(data))


@dataclass(frozen=True)
class Demonstrations:
    """Transitions of replayed planner solutions, in the env's spaces.

    Attributes:
        observations, next_observations: (N, D) float32 env observations.
        actions: (N, A) float32 env actions in the action box ([-1, 1]).
        rewards: (N,) float32 env rewards (the env's reward config: the paper's by default).
        dones: (N,) bool, ``terminated`` of the step (the env never truncates).
        episodes: (N,) int64 index of the demonstration each transition belongs to.
        scenes: (E,) int64 scene index of each demonstration (E demonstrations).
        starts: (E, 3) float64 start point of each demonstration, mm.
        info: counts of the generation (problems, solved, replayed to the target, seconds).
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    dones: np.ndarray
    episodes: np.ndarray
    scenes: np.ndarray
    starts: np.ndarray
    info: Mapping[str, Any]

    def __len__(self) -> int:
        return int(self.rewards.shape[0])

    def save(self, path: Path) -> Path:
        """Write an ``.npz`` atomically (the ``info`` counts as a JSON string)."""
        buffer = io.BytesIO()
        np.savez_compressed(buffer, info=np.array(json.dumps(dict(self.info))),
                            **{name: getattr(self, name) for name in _ARRAYS})
        atomic_write_bytes(Path(path), buffer.getvalue())
        return Path(path)

    @classmethod
    def load(cls, path: Path) -> "Demonstrations":
        """Read a file written by :meth:`save`."""
        with np.load(Path(path), allow_pickle=False) as data:
            arrays = {name: data[name] for name in _ARRAYS}
            info = json.loads(str(data["info"]))
        return cls(info=info, **arrays)


_ARRAYS = ("observations", "actions", "rewards", "next_observations", "dones", "episodes", "scenes", "starts")


def plan_actions(plan: Any, max_angle: float, action_mode: str) -> np.ndarray:
    """(n, 1) float32 env actions that replay ``plan``: the roll increments (``increment``) or the
    absolute bevel angles (``absolute``), wrapped to (-pi, pi] and divided by ``max_angle``.

    The half-open interval matters: most sampling-planner steps either keep the bending plane
    (roll 0) or flip it (roll pi), and a flip written sometimes as +1 and sometimes as -1 would
    teach a cloned actor the average of the two, 0, the opposite of a flip."""
    angles = np.asarray(plan.rolls if action_mode == "increment" else plan.actions, dtype=np.float64)
    wrapped = math.pi - np.remainder(math.pi - angles, 2.0 * math.pi)
    wrapped[wrapped <= -math.pi + 1e-9] = math.pi  # a roll just above pi rounds to -pi above
    return np.clip(wrapped / max_angle, -1.0, 1.0).astype(np.float32)[:, None]


class _Recorder:
    """Replays action sequences through an env and gathers the transitions of those that reach
    the target into :class:`Demonstrations`."""

    def __init__(self, env: NeedleSteeringEnv) -> None:
        self.env = env
        self.rows: list[tuple] = []
        self.episodes: list[int] = []
        self.origins: list[tuple[int, np.ndarray]] = []

    def replay(self, scene: int, start: np.ndarray, actions: np.ndarray) -> bool:
        """Step ``actions`` from ``start``; keep the episode (and return True) if it reaches the target."""
        obs, _ = self.env.reset(options={"scene": int(scene), "start": start})
        out = []
        info: dict[str, Any] = {}
        for action in actions:
            next_obs, reward, terminated, truncated, info = self.env.step(action)
            out.append((obs, action, float(reward), next_obs, bool(terminated)))
            obs = next_obs
            if terminated or truncated:
                break
        if not info.get("is_success", False):
            return False
        self.rows.extend(out)
        self.episodes.extend([len(self.origins)] * len(out))
        self.origins.append((int(scene), np.asarray(start, dtype=np.float64)))
        return True

    def result(self, info: Mapping[str, Any]) -> Demonstrations:
        if not self.rows:
            raise RuntimeError(f"demonstrations: no episode reached the target ({dict(info)})")
        obs, actions, rewards, next_obs, dones = zip(*self.rows)
        return Demonstrations(
            observations=np.asarray(obs, dtype=np.float32), actions=np.asarray(actions, dtype=np.float32),
            rewards=np.asarray(rewards, dtype=np.float32), next_observations=np.asarray(next_obs, dtype=np.float32),
            dones=np.asarray(dones, dtype=bool), episodes=np.asarray(self.episodes, dtype=np.int64),
            scenes=np.array([scene for scene, _ in self.origins], dtype=np.int64),
            starts=np.array([start for _, start in self.origins], dtype=np.float64).reshape(-1, 3),
            info={**dict(info), "transitions": len(self.rows)})


def generate_demonstrations(env: NeedleSteeringEnv, config: DemoConfig, progress: bool = False,
                            starts: Sequence[np.ndarray] | None = None) -> Demonstrations:
    """Plan problems on every scene of ``env`` (the training scenes) with the sampling planner and
    replay the solved ones through ``env`` (see the module docstring).

    ``starts``: one (P, 3) mm array of start points per scene (e.g. a vector env's start pool, so
    the demonstrations start where the training episodes start); None draws
    ``config.starts_per_scene`` per scene with the env's ``sample_starts`` (seed ``config.seed``).
    """
    if env.config.curvature_model != "constant":
        raise ValueError("demonstrations: only the paper's constant-curvature needle is supported, "
                         f"not curvature_model {env.config.curvature_model!r}")
    cfg = env.config
    planner = SamplingPlanner(config.planner, SamplingConfig(
        time_limit=config.time_limit, seed=config.seed, step_length=cfg.step_length, kappa=cfg.kappa,
        max_insertion=cfg.max_insertion, target_radius=cfg.target_radius, needle_radius=cfg.needle_radius))
    rng = np.random.default_rng(config.seed)
    recorder = _Recorder(env)
    counts = {"problems": 0, "solved": 0, "replayed": 0, "replay_mismatch": 0}
    t0 = time.perf_counter()
    for scene in tqdm(range(env.n_scenes), desc="demonstrations", unit="scene", disable=not progress):
        points = np.asarray(env.sample_starts(scene, rng, config.starts_per_scene) if starts is None
                            else starts[scene], dtype=np.float64).reshape(-1, 3)
        plans = planner.plan_many(env.get_scene(scene), list(points), env._scene_context(scene).target)
        for start, plan in zip(points, plans):
            counts["problems"] += 1
            if plan.status != "reached":
                continue
            counts["solved"] += 1
            reached = recorder.replay(scene, start, plan_actions(plan, cfg.max_angle, cfg.action_mode))
            counts["replayed" if reached else "replay_mismatch"] += 1
    info = {**counts, "planner": config.planner, "seconds": round(time.perf_counter() - t0, 2),
            "scenes": env.n_scenes, "starts": "drawn" if starts is None else "given", "seed": config.seed}
    demos = recorder.result(info)
    log.info("demonstrations: %(replayed)d of %(problems)d problems (%(transitions)d transitions) in %(seconds).1f s",
             demos.info)
    return demos


def reobserve(demos: Demonstrations, env: NeedleSteeringEnv) -> Demonstrations:
    """The same demonstrations replayed in ``env`` (same scenes and action mode, e.g. another
    observation mode or reward): each episode's actions from its start; the episodes that no
    longer reach the target (none, unless the task changed) are dropped and counted."""
    recorder = _Recorder(env)
    for episode, (scene, start) in enumerate(zip(demos.scenes.tolist(), demos.starts)):
        recorder.replay(scene, start, demos.actions[demos.episodes == episode])
    return recorder.result({**dict(demos.info), "replayed": len(recorder.origins),
                            "reobserve_dropped": len(demos.scenes) - len(recorder.origins)})


class DemoReplayBuffer(ReplayBuffer):
    """An SB3 ``ReplayBuffer`` whose every sampled batch holds ``demo_fraction`` demonstration
    transitions (all of it while the buffer is empty), drawn uniformly from a separate, fixed store
    (RLPD's symmetric sampling, Ball et al. 2023). Rewards are scaled by VecNormalize at sampling
    time, as the online ones are."""

    def __init__(self, *args: Any, demo_fraction: float = 0.5, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if not 0.0 < demo_fraction < 1.0:
            raise ValueError(f"DemoReplayBuffer: demo_fraction must be in (0, 1), got {demo_fraction!r}")
        self.demo_fraction = float(demo_fraction)
        self.demo_arrays: tuple[np.ndarray, ...] | None = None

    def set_demonstrations(self, demos: Demonstrations) -> int:
        """Keep ``demos`` as the store the batches draw from; returns its size."""
        self.demo_arrays = (demos.observations, demos.actions, demos.next_observations,
                            demos.dones.astype(np.float32)[:, None], demos.rewards.astype(np.float32)[:, None])
        return len(demos)

    def sample(self, batch_size: int, env: Any = None) -> ReplayBufferSamples:
        if self.demo_arrays is None:
            return super().sample(batch_size, env)
        n_demo = batch_size if self.size() == 0 else int(round(batch_size * self.demo_fraction))
        index = np.random.randint(0, self.demo_arrays[0].shape[0], size=n_demo)
        obs, actions, next_obs, dones, rewards = (array[index] for array in self.demo_arrays)
        demo = ReplayBufferSamples(*map(self.to_torch, (self._normalize_obs(obs, env), actions,
                                                        self._normalize_obs(next_obs, env), dones,
                                                        self._normalize_reward(rewards, env))))
        if n_demo == batch_size:
            return demo
        online = super().sample(batch_size - n_demo, env)
        return ReplayBufferSamples(*(None if a is None else torch.cat([a, b]) for a, b in zip(online, demo)))


def seed_replay_buffer(model: BaseAlgorithm, demos: Demonstrations) -> int:
    """Add every demonstration transition to ``model.replay_buffer`` (SB3 stores the raw reward;
    VecNormalize scales it when a batch is sampled), or hand them to a :class:`DemoReplayBuffer`;
    returns the number added."""
    buffer = model.replay_buffer
    if isinstance(buffer, DemoReplayBuffer):
        return buffer.set_demonstrations(demos)
    n_envs = buffer.n_envs
    count = len(demos) - len(demos) % n_envs  # whole rows of n_envs transitions
    infos = [{} for _ in range(n_envs)]
    for i in range(0, count, n_envs):
        rows = slice(i, i + n_envs)
        buffer.add(demos.observations[rows], demos.next_observations[rows], demos.actions[rows],
                   demos.rewards[rows], demos.dones[rows].astype(np.float32), infos)
    return count


def warm_reward_statistics(vecnormalize: VecNormalize, demos: Demonstrations) -> None:
    """Update VecNormalize's running return statistics with the demonstrations' discounted returns,
    accumulated as VecNormalize does online (``ret = ret * gamma + r``, reset at each episode end)."""
    returns = np.empty(len(demos))
    ret = 0.0
    for i, (reward, done) in enumerate(zip(demos.rewards.tolist(), demos.dones.tolist())):
        ret = ret * vecnormalize.gamma + reward
        returns[i] = ret
        if done:
            ret = 0.0
    vecnormalize.ret_rms.update(returns)


def behaviour_clone(model: BaseAlgorithm, demos: Demonstrations, steps: int, batch_size: int,
                    learning_rate: float, seed: int = 0) -> list[float]:
    """Fit ``model``'s actor to the demonstrations for ``steps`` Adam steps; returns the loss per
    step. SAC / PPO: negative log-likelihood of the action (clipped to +-0.999 for SAC's tanh);
    DDPG: mean squared error of the deterministic action, then the target actor is synced."""

    if steps <= 0:
        return []
    device = model.device
    obs = torch.as_tensor(demos.observations, device=device)
    actions = torch.as_tensor(demos.actions, device=device)
    if isinstance(model, SAC):
        net = model.actor
        actions = actions.clamp(-0.999, 0.999)

        def loss_fn(o: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
            mean, log_std, kwargs = net.get_action_dist_params(o)
            return -net.action_dist.proba_distribution(mean, log_std, **kwargs).log_prob(a).mean()
    elif isinstance(model, DDPG):
        net = model.actor

        def loss_fn(o: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
            return torch.nn.functional.mse_loss(net(o), a)
    elif isinstance(model, PPO):
        net = model.policy

        def loss_fn(o: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
            return -net.get_distribution(o).log_prob(a).mean()
    else:
        raise ValueError(f"behaviour cloning: unsupported algorithm {type(model).__name__}")
    params = [p for name, p in net.named_parameters() if not name.startswith(("value_net", "mlp_extractor.value"))]
    optimiser = torch.optim.Adam(params, lr=learning_rate)
    generator = torch.Generator().manual_seed(seed)
    losses = []
    net.set_training_mode(True)
    for _ in range(steps):
        index = torch.randint(0, obs.shape[0], (batch_size,), generator=generator)
        loss = loss_fn(obs[index], actions[index])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(float(loss.detach()))
    net.set_training_mode(False)
    if isinstance(model, DDPG):
        model.actor_target.load_state_dict(model.actor.state_dict())
    return losses


def warm_up_critic(model: BaseAlgorithm, steps: int) -> list[float]:
    """``steps`` TD updates of the critic(s) of an SAC or DDPG ``model`` on batches of its replay
    buffer (the demonstrations, before any env step), the actor held fixed: policy evaluation of the
    cloned actor, so that the first actor updates follow a critic that has seen the target reward.
    The TD target is the algorithm's own (SAC: the twin-critic minimum with the entropy term at the
    current temperature; DDPG: the target actor's action), and the target networks track the
    critics by Polyak averaging with the model's ``tau``. Returns the critic loss per step."""
    losses = []
    model.policy.set_training_mode(True)
    for _ in range(steps):
        data = model.replay_buffer.sample(model.batch_size, env=model._vec_normalize_env)
        with torch.no_grad():
            if isinstance(model, SAC):
                next_actions, next_log_prob = model.actor.action_log_prob(data.next_observations)
                coef = torch.exp(model.log_ent_coef) if model.ent_coef_optimizer is not None else model.ent_coef_tensor
            else:
                next_actions, next_log_prob, coef = model.actor_target(data.next_observations), None, None
            next_q = torch.cat(model.critic_target(data.next_observations, next_actions), dim=1)
            next_q, _ = torch.min(next_q, dim=1, keepdim=True)
            if next_log_prob is not None:
                next_q = next_q - coef * next_log_prob.reshape(-1, 1)
            target = data.rewards + (1.0 - data.dones) * model.gamma * next_q
        loss = 0.5 * sum(torch.nn.functional.mse_loss(q, target) for q in model.critic(data.observations, data.actions))
        model.critic.optimizer.zero_grad()
        loss.backward()
        model.critic.optimizer.step()
        polyak_update(model.critic.parameters(), model.critic_target.parameters(), model.tau)
        losses.append(float(loss.detach()))
    model.policy.set_training_mode(False)
    return losses


def apply_demonstrations(model: BaseAlgorithm, env: Any, demos: Demonstrations, config: DemoConfig,
                         seed: int = 0) -> dict[str, Any]:
    """Steps 1-4 of the module docstring on a freshly built ``model`` whose (possibly
    VecNormalize-wrapped) training env is ``env``; returns what was done, for ``summary.json``."""
    record: dict[str, Any] = {**dict(demos.info), "bc_steps": config.bc_steps}
    t0 = time.perf_counter()
    if isinstance(env, VecNormalize) and env.norm_reward:
        warm_reward_statistics(env, demos)
        record["return_std"] = float(np.sqrt(env.ret_rms.var))
    losses = behaviour_clone(model, demos, config.bc_steps, config.bc_batch_size, config.bc_learning_rate, seed)
    if losses:
        record["bc_loss_first_last"] = [round(losses[0], 4), round(float(np.mean(losses[-50:])), 4)]
    if isinstance(model, OffPolicyAlgorithm) and config.seed_buffer:
        record["buffer_seeded"] = seed_replay_buffer(model, demos)
        if config.critic_steps:
            losses = warm_up_critic(model, config.critic_steps)
            record["critic_steps"] = config.critic_steps
            record["critic_loss_first_last"] = [round(losses[0], 4), round(float(np.mean(losses[-50:])), 4)]
    record["apply_seconds"] = round(time.perf_counter() - t0, 2)
    return record
