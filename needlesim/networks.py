"""Policies the paper needs that SB3's stock ``MlpPolicy`` cannot express.

FNPG-NH's PPO uses a different activation per hidden layer (actor: ReLU then Tanh; critic: ReLU
then linear). SB3's ``MlpPolicy`` applies one ``activation_fn`` to every hidden layer, so
:class:`PaperActorCriticPolicy` swaps in an MLP extractor that takes one activation per layer.
Everything else (Gaussian action head, value head, orthogonal init, optimiser) is SB3's.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "leaky_relu": nn.LeakyReLU,
    "gelu": nn.GELU,
    "sigmoid": nn.Sigmoid,
    "linear": nn.Identity,
    "identity": nn.Identity,
}


def activation_class(name: str) -> type[nn.Module]:
    """Return the torch module class for an activation name such as ``"relu"`` or ``"linear"``."""
    key = str(name).lower()
    if key not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; choose one of {sorted(ACTIVATIONS)}")
    return ACTIVATIONS[key]


def _mlp(in_dim: int, sizes: Sequence[int], activations: Sequence[str]) -> nn.Sequential:
    if len(sizes) != len(activations):
        raise ValueError(
            f"per-layer activations: {len(sizes)} layers {list(sizes)} but {len(activations)} "
            f"activations {list(activations)}"
        )
    layers: list[nn.Module] = []
    for size, act in zip(sizes, activations):
        layers += [nn.Linear(in_dim, int(size)), activation_class(act)()]
        in_dim = int(size)
    return nn.Sequential(*layers)


class PerLayerMlpExtractor(nn.Module):
    """Separate actor and critic MLPs, each hidden layer with its own activation."""

    def __init__(
        self,
        feature_dim: int,
        pi_sizes: Sequence[int],
        vf_sizes: Sequence[int],
        pi_activations: Sequence[str],
        vf_activations: Sequence[str],
    ) -> None:
        super().__init__()
        self.policy_net = _mlp(feature_dim, pi_sizes, pi_activations)
        self.value_net = _mlp(feature_dim, vf_sizes, vf_activations)
        self.latent_dim_pi = int(pi_sizes[-1]) if pi_sizes else feature_dim
        self.latent_dim_vf = int(vf_sizes[-1]) if vf_sizes else feature_dim

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return (actor latent, critic latent)."""
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        """Actor latent features."""
        return self.policy_net(features)

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        """Critic latent features."""
        return self.value_net(features)


class PaperActorCriticPolicy(ActorCriticPolicy):
    """SB3 ``ActorCriticPolicy`` with one activation per hidden layer (FNPG-NH's PPO networks).

    ``net_arch`` must be ``{"pi": [...], "vf": [...]}``; ``pi_activations`` / ``vf_activations``
    name one activation per layer (``"relu"``, ``"tanh"``, ``"linear"``, ...).
    """

    def __init__(
        self,
        *args: Any,
        pi_activations: Sequence[str] = ("relu", "tanh"),
        vf_activations: Sequence[str] = ("relu", "linear"),
        **kwargs: Any,
    ) -> None:
        self.pi_activations = [str(a) for a in pi_activations]
        self.vf_activations = [str(a) for a in vf_activations]
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        arch = self.net_arch
        if not isinstance(arch, dict) or set(arch) != {"pi", "vf"}:
            raise ValueError(f"PaperMlpPolicy: net_arch must be {{'pi': [...], 'vf': [...]}}, got {arch!r}")
        self.mlp_extractor = PerLayerMlpExtractor(
            self.features_dim, arch["pi"], arch["vf"], self.pi_activations, self.vf_activations
        ).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(pi_activations=self.pi_activations, vf_activations=self.vf_activations)
        return data


# Name used in the YAML configs, like SB3's "MlpPolicy".
CUSTOM_POLICIES: dict[str, type[ActorCriticPolicy]] = {"PaperMlpPolicy": PaperActorCriticPolicy}

PaperMlpPolicy = PaperActorCriticPolicy
"""The name the configs use (``policy: needlesim.networks.PaperMlpPolicy``, importable by RL Zoo)."""
