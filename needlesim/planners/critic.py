"""A trained critic as plain numpy weights: the value of many needle states at once.

:class:`NumpyCritic` copies the critic of a stable-baselines3 model into numpy arrays (the
layers of :func:`needlesim.planners.rollout.torch_layers`): SAC's twin Q networks and
DDPG/TD3's Q network(s), ``Q(s, a)``, or PPO's state-value network, ``V(s)``. The
policy-guided search (:mod:`needlesim.planners.search`) ranks its tree's nodes by
:meth:`NumpyCritic.value` and the rolls it branches with by :meth:`NumpyCritic.q`.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from needlesim.planners.rollout import apply_layers, torch_layers

__all__ = ["NumpyCritic"]


class NumpyCritic:
    """The critic of an SB3 ``SAC``, ``DDPG``/``TD3`` or ``PPO`` model in numpy.

    Args:
        model: the loaded model (flat ``Box`` observation).
        actor: the deterministic actor (``(N, D) -> (N, A)``, e.g. a
            :class:`~needlesim.planners.rollout.NumpyActor`), for ``V(s) = Q(s, actor(s))``
            of a Q critic.

    ``has_q`` says whether :meth:`q` scores actions (SAC, DDPG/TD3) or only states (PPO).
    Values are in the model's (possibly normalised) reward units: only their order is used.
    """

    def __init__(self, model: Any, actor: Callable[[np.ndarray], np.ndarray]) -> None:
        policy = model.policy
        self.actor = actor
        self.observation_size = int(np.prod(model.observation_space.shape))
        self.q_networks: list[list[tuple[str, Any]]] = []
        self.value_layers: list[tuple[str, Any]] = []
        critic = getattr(policy, "critic", None)
        if critic is not None and hasattr(critic, "q_networks"):  # SAC, DDPG / TD3
            self.q_networks = [torch_layers(network) for network in critic.q_networks]
        elif hasattr(policy, "mlp_extractor") and hasattr(policy, "value_net"):  # PPO / A2C
            self.value_layers = torch_layers([policy.mlp_extractor.value_net, policy.value_net])
        else:
            raise ValueError(f"cannot read the critic of a {type(model).__name__} model (expected SAC, DDPG/TD3 or PPO)")

    @property
    def has_q(self) -> bool:
        """True for an action-value critic (SAC, DDPG/TD3), False for PPO's state value."""
        return bool(self.q_networks)

    def _observations(self, observations: np.ndarray) -> np.ndarray:
        return np.asarray(observations, dtype=np.float32).reshape(-1, self.observation_size)

    def q(self, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(N,) ``Q(s, a)`` of (N, D) observations and (N, A) actions in the [-1, 1] box: the
        smallest of the twin Q networks (SAC's and TD3's own pessimism).

        Raises:
            ValueError: for a state-value (PPO) critic.
        """
        if not self.q_networks:
            raise ValueError("a state-value (PPO) critic has no Q(s, a); use value()")
        inputs = np.concatenate([self._observations(observations),
                                 np.asarray(actions, dtype=np.float32).reshape(len(observations), -1)], axis=1)
        values = [apply_layers(layers, inputs)[:, 0] for layers in self.q_networks]
        return np.min(np.stack(values), axis=0).astype(np.float64)

    def value(self, observations: np.ndarray) -> np.ndarray:
        """(N,) state values: ``Q(s, actor(s))`` for a Q critic, ``V(s)`` for PPO."""
        observations = self._observations(observations)
        if self.q_networks:
            return self.q(observations, self.actor(observations))
        return apply_layers(self.value_layers, observations)[:, 0].astype(np.float64)
