"""Fast policy rollout: a trained actor as plain numpy weights, many needles at once.

:class:`NumpyActor` copies the deterministic actor of a stable-baselines3 SAC, DDPG/TD3 or
PPO model into numpy arrays (linear layers and activations; SAC's tanh squash, PPO's clip
to the action bounds), so a batch of observations costs a few matrix products instead of a
``model.predict`` call per needle (120-180 us each, DESIGN.md).

:func:`rollout` advances M needles, on one or several scenes, in a
:class:`needlesim.env.vector.NeedleBatch` (batched kinematics, grid observations, the exact
swept check where the grid cannot clear a step) until every episode has ended, and returns
one :class:`needlesim.plan.Plan` per needle. Every plan is then re-validated from scratch by
the exact validator (:func:`needlesim.planners.base.finish_plan`): a plan the validator
rejects is never a success, whatever the rollout said.
"""

from __future__ import annotations

import functools
import time
from typing import Any, Callable, Sequence

import numpy as np

from needlesim.plan import Plan
from gymnasium import spaces

__all__ = ["NumpyActor", "apply_layers", "record_plan", "rollout", "rollout_path", "torch_layers"]

_STATUS = {0: "max_depth", 1: "reached", 2: "collision", 3: "out_of_bounds", 4: "max_depth"}


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def torch_layers(modules: Any) -> list[tuple[str, Any]]:
    """The (kind, value) numpy layers of torch ``modules`` (an iterable of modules), in order:
    ``("linear", (weight (in, out) float32, bias))`` and ``("act", function)``."""
    # lazy: torch is heavy; only the policy planners need it
    from torch import nn

    layers: list[tuple[str, Any]] = []
    for module in modules:
        if isinstance(module, nn.Linear):
            weight = module.weight.detach().cpu().numpy().astype(np.float32).T.copy()
            bias = module.bias.detach().cpu().numpy().astype(np.float32).copy() if module.bias is not None else None
            layers.append(("linear", (weight, bias)))
        elif isinstance(module, nn.ReLU):
            layers.append(("act", _relu))
        elif isinstance(module, nn.Tanh):
            layers.append(("act", np.tanh))
        elif isinstance(module, nn.Sigmoid):
            layers.append(("act", _sigmoid))
        elif isinstance(module, nn.LeakyReLU):
            slope = float(module.negative_slope)
            layers.append(("act", lambda x, a=slope: np.where(x > 0, x, a * x)))
        elif isinstance(module, nn.ELU):
            alpha = float(module.alpha)
            layers.append(("act", lambda x, a=alpha: np.where(x > 0, x, a * np.expm1(x))))
        elif isinstance(module, (nn.Identity, nn.Flatten)):
            continue
        elif isinstance(module, nn.Sequential):
            layers.extend(torch_layers(module))
        else:
            raise ValueError(f"the fast rollout cannot evaluate a {type(module).__name__} layer")
    return layers



def apply_layers(layers: list[tuple[str, Any]], x: np.ndarray) -> np.ndarray:
    """``x`` (N, D) through the layers of :func:`torch_layers`."""
    for kind, value in layers:
        if kind == "linear":
            weight, bias = value
            x = x @ weight
            if bias is not None:
                x = x + bias
        else:
            x = value(x)
    return x



class NumpyActor:
    """The actor of an SB3 model in numpy: its deterministic action and samples of its policy.

    Args:
        model: a loaded SB3 ``SAC``, ``DDPG``/``TD3`` or ``PPO`` model with a flat ``Box``
            observation (not a HER ``Dict`` one).
        noise_std: for DDPG/TD3, which have no action distribution of their own, the standard
            deviation (in the [-1, 1] action box) of the Gaussian noise :meth:`sample` adds to
            the deterministic action. Ignored for SAC and PPO, whose learned distribution is used.
        temperature: factor on the standard deviation of :meth:`sample` (1: the policy's own).

    Calling it maps (N, D) float32 observations to (N, A) float64 actions in the action
    space's [-1, 1] box, equal to ``model.predict(obs, deterministic=True)`` to float32
    rounding (tests/test_planners_rollout.py). :meth:`sample` draws from the policy instead,
    as ``model.predict(obs, deterministic=False)`` does for SAC and PPO.
    """

    def __init__(self, model: Any, noise_std: float = 0.1, temperature: float = 1.0) -> None:

        if not isinstance(model.observation_space, spaces.Box):
            raise ValueError(
                f"the fast rollout needs a flat Box observation, this model has "
                f"{type(model.observation_space).__name__} (a HER model: use PolicyPlanner.plan)"
            )
        if not (isinstance(noise_std, (int, float)) and np.isfinite(noise_std) and noise_std >= 0):
            raise ValueError(f"noise_std must be a finite number >= 0, got {noise_std!r}")
        if not (isinstance(temperature, (int, float)) and np.isfinite(temperature) and temperature > 0):
            raise ValueError(f"temperature must be a finite number > 0, got {temperature!r}")
        self.temperature = float(temperature)
        policy = model.policy
        name = type(model).__name__
        self.layers: list[tuple[str, Any]] = []  # the trunk: observation -> latent features
        self.squash = False
        self.noise_std = float(noise_std)
        self._log_std_head: list[tuple[str, Any]] | None = None  # SAC: latent -> log std
        self._log_std: np.ndarray | None = None  # PPO: state-independent log std
        if hasattr(policy, "actor") and hasattr(policy.actor, "latent_pi"):  # SAC
            if getattr(policy.actor, "use_sde", False):
                raise ValueError("the fast rollout does not support gSDE actors (use_sde=True)")
            self._extractor(policy.actor.features_extractor)
            self.layers = self._sequential(policy.actor.latent_pi)
            self.mean_head = self._sequential([policy.actor.mu])
            self._log_std_head = self._sequential([policy.actor.log_std])
            self.squash = True
        elif hasattr(policy, "actor") and hasattr(policy.actor, "mu"):  # DDPG / TD3
            self._extractor(policy.actor.features_extractor)
            self.layers = self._sequential(policy.actor.mu)
            self.mean_head = []
        elif hasattr(policy, "mlp_extractor") and hasattr(policy, "action_net"):  # PPO / A2C
            if getattr(policy, "use_sde", False):
                raise ValueError("the fast rollout does not support gSDE policies (use_sde=True)")
            extractor = policy.pi_features_extractor if hasattr(policy, "pi_features_extractor") else policy.features_extractor
            self._extractor(extractor)
            self.layers = self._sequential(policy.mlp_extractor.policy_net)
            self.mean_head = self._sequential([policy.action_net])
            self._log_std = policy.log_std.detach().cpu().numpy().astype(np.float64).copy()
        else:
            raise ValueError(f"cannot read the actor of a {name} model (expected SAC, DDPG/TD3 or PPO)")
        space = model.action_space
        self.low = np.asarray(space.low, dtype=np.float64)
        self.high = np.asarray(space.high, dtype=np.float64)
        self.observation_size = int(np.prod(model.observation_space.shape))

    @functools.cached_property
    def kernel_tables(self) -> Any:
        """The compiled rollout's tables of this actor
        (:func:`needlesim.planners.compiled_rollout.actor_tables`), or why it has none (a string)."""
        # lazy: the compiled rollout's driver is needed only when it runs
        from needlesim.planners.compiled_rollout import actor_tables

        return actor_tables(self, {_relu: "relu", np.tanh: "tanh", _sigmoid: "sigmoid"})

    def _extractor(self, extractor: Any) -> None:
        if type(extractor).__name__ != "FlattenExtractor":
            raise ValueError(f"the fast rollout needs SB3's FlattenExtractor, got {type(extractor).__name__}")

    def _sequential(self, modules: Any) -> list[tuple[str, Any]]:
        return torch_layers(modules)

    @staticmethod
    def _apply(layers: list[tuple[str, Any]], x: np.ndarray) -> np.ndarray:
        return apply_layers(layers, x)

    def _latent(self, observations: np.ndarray) -> np.ndarray:
        return self._apply(self.layers, np.asarray(observations, dtype=np.float32).reshape(-1, self.observation_size))

    def _to_box(self, x: np.ndarray) -> np.ndarray:
        """Pre-squash (SAC) or raw (DDPG, PPO) actions -> the action box."""
        if self.squash:
            x = np.tanh(x)  # SAC: the squashed Gaussian; the action space is [-1, 1]
            return self.low + 0.5 * (x + 1.0) * (self.high - self.low)
        return np.clip(x, self.low, self.high)

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        """(N, A) deterministic actions of (N, D) observations."""
        latent = self._latent(observations)
        return self._to_box(self._apply(self.mean_head, latent).astype(np.float64))

    def sample(self, observations: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(N, A) actions drawn from the policy at (N, D) observations: SAC's squashed
        Gaussian (its log std clipped to SB3's [-20, 2]), PPO's Gaussian clipped to the box,
        DDPG's deterministic action plus N(0, ``noise_std``) noise, clipped; each std times
        ``temperature``."""
        latent = self._latent(observations)
        mean = self._apply(self.mean_head, latent).astype(np.float64)
        if self._log_std_head is not None:
            std = np.exp(np.clip(self._apply(self._log_std_head, latent).astype(np.float64), -20.0, 2.0))
        elif self._log_std is not None:
            std = np.broadcast_to(np.exp(self._log_std), mean.shape)
        else:
            std = np.full(mean.shape, self.noise_std)
        return self._to_box(mean + self.temperature * std * rng.standard_normal(mean.shape))


def rollout(
    contexts: Sequence[Any],
    scene_of: np.ndarray,
    starts: np.ndarray,
    config: Any,
    actor: NumpyActor | Callable[[np.ndarray], np.ndarray],
    bank: Any = None,
    explore: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
    quaternions: np.ndarray | None = None,
    state: dict[str, np.ndarray] | None = None,
    first_actions: np.ndarray | None = None,
    grids: Any = None,
    compiled: bool = True,
) -> tuple[list[dict[str, Any]], float]:
    """Roll the actor out from ``starts`` (M, 3) mm, needle m on ``contexts[scene_of[m]]``,
    in the insertion frame or in ``quaternions`` (M, 4) (tilted starts, observed in their
    start frame: :class:`~needlesim.env.observations.StartFrame`).

    ``bank``: the contexts' grid bank if already built. ``explore`` (M,) bool: needles whose
    every action is drawn with ``actor.sample(observations, rng)`` (a :class:`NumpyActor`)
    instead of the deterministic ``actor(observations)``. ``state``: episodes continued from
    the middle (:meth:`~needlesim.env.vector.NeedleBatch.place`'s ``state``: orientation,
    bevel, depth, last action per needle; default: fresh episodes in the insertion frame).
    ``first_actions`` (M, A): the first step's actions in the [-1, 1] box instead of the
    actor's. Returns one record per needle (``poses`` (n+1, 7), ``bevels`` (n,), ``rolls``
    (n,), ``actions`` (n,) the clipped actions, ``clearances`` (n,) grid clearance in mm at
    each step's end, ``termination`` code, ``min_clearance``: the smallest of
    ``clearances``, inf for none) and the wall time of the rollout in seconds.

    The rollout runs compiled (:mod:`needlesim.planners.compiled_rollout`: the same rollouts
    to float rounding) when ``compiled`` and :func:`rollout_path` allow it, else in numpy.
    ``grids``: the bank's :class:`~needlesim.planners.compiled_rollout.BankTables` if built
    already (a one-scene bank's tables copy its grids).
    """
    # lazy: loads FCL, trimesh, scipy; needed only when this runs
    from needlesim.env.vector import NeedleBatch

    scene_of = np.asarray(scene_of, dtype=np.int64)
    m = len(scene_of)
    sampled = np.zeros(m, dtype=bool) if explore is None else np.asarray(explore, dtype=bool).reshape(m)
    if sampled.any() and (rng is None or not hasattr(actor, "sample")):
        raise ValueError("explore needs an actor with a sample(observations, rng) method and an rng")
    if compiled and rollout_path(config, actor, contexts) == "compiled":
        # lazy: numba and the kernel's driver load only when a compiled rollout runs
        from needlesim.clearance_grid import GridBank
        from needlesim.planners.compiled_rollout import bank_tables, compiled_rollout
        from needlesim.planners.rollout_kernels import load_rollout_kernel

        if grids is None:
            grids = bank_tables(bank if bank is not None else GridBank([c.clearance for c in contexts]))
        records, elapsed, _ = compiled_rollout(load_rollout_kernel(), actor.kernel_tables, grids, contexts, scene_of,
                                               starts, config, actor, sampled, rng, quaternions, state, first_actions)
        return records, elapsed
    # Contact fractions only where the outcome depends on them: the same terminations (tested).
    batch = NeedleBatch(contexts, config, m, exact_fractions=False, bank=bank)
    began = time.perf_counter()
    batch.place(np.arange(m), scene_of, np.asarray(starts, dtype=np.float64).reshape(m, 3),
                None if quaternions is None else np.asarray(quaternions, dtype=np.float64).reshape(m, 4), state)
    limit = config.max_steps + 1
    poses = np.empty((limit + 1, m, 7))
    bevels = np.empty((limit, m))
    rolls = np.empty((limit, m))
    actions_taken = np.empty((limit, m))
    clearances = np.empty((limit, m))
    poses[0, :, :3], poses[0, :, 3:] = batch.position, batch.quaternion
    length = np.zeros(m, dtype=np.int64)
    min_clearance = np.full(m, np.inf)
    active = np.arange(m)
    for step_index in range(limit):
        if len(active) == 0:
            break
        draw = sampled[active]
        if step_index == 0 and first_actions is not None:
            actions = np.asarray(first_actions, dtype=np.float64).reshape(m, -1)
        elif draw.any():
            observations = batch.observe(active)
            actions = np.empty((len(active), actor.low.size))  # type: ignore[union-attr]
            actions[draw] = actor.sample(observations[draw], rng)  # type: ignore[union-attr]
            if not draw.all():
                actions[~draw] = actor(observations[~draw])
        else:
            actions = actor(batch.observe(active))
        events = batch.step(actions, active)
        poses[step_index + 1, active, :3] = batch.position[active]
        poses[step_index + 1, active, 3:] = batch.quaternion[active]
        bevels[step_index, active] = batch.bevel[active]
        rolls[step_index, active] = events["roll"]
        actions_taken[step_index, active] = batch.last_action[active]
        clearances[step_index, active] = events["clearance"]
        min_clearance[active] = np.minimum(min_clearance[active], events["clearance"])
        length[active] += 1
        active = active[events["termination"] == 0]
    elapsed = time.perf_counter() - began
    records = [
        {"poses": poses[: length[j] + 1, j].copy(), "bevels": bevels[: length[j], j].copy(),
         "rolls": rolls[: length[j], j].copy(), "actions": actions_taken[: length[j], j].copy(),
         "clearances": clearances[: length[j], j].copy(), "termination": int(batch.termination[j]),
         "min_clearance": float(min_clearance[j])}
        for j in range(m)
    ]
    return records, elapsed


def rollout_path(config: Any, actor: Any, contexts: Sequence[Any]) -> str:
    """``"compiled"`` when :func:`rollout` runs this task, actor and scenes on the compiled
    kernel, else ``"numpy (<why>)"`` (for ``plan.info["rollout_path"]``)."""
    # lazy: numba and the kernel's driver load only when a compiled rollout can run
    from needlesim.planners.compiled_rollout import unsupported
    from needlesim.planners.rollout_kernels import load_rollout_kernel

    reason = unsupported(config, actor, contexts)
    if reason is None and load_rollout_kernel() is None:
        reason = "numba is not available"
    return "compiled" if reason is None else f"numpy ({reason})"


def record_plan(record: dict[str, Any], target: np.ndarray, config: Any, planner: str, seconds: float,
                info: dict[str, Any]) -> Plan:
    """The :class:`Plan` of one rollout record (status from the rollout; not yet validated)."""
    status = _STATUS[record["termination"]]
    return Plan(
        poses=record["poses"], actions=record["bevels"], rolls=record["rolls"], target=np.asarray(target, dtype=np.float64),
        step_length=config.step_length, kappa=config.kappa, planner=planner, computation_time=seconds,
        reached_target=status == "reached", status=status, target_radius=config.target_radius, info=info,
    )
