"""Training configuration: the paper's hyperparameters, one RL Zoo hyperparameter file per algorithm.

A config file maps an environment id to one flat mapping of options, in the RL Baselines3 Zoo's
format, and the shipped files run unchanged under ``python -m rl_zoo3.train`` (docs/training.md)::

    needlesim/NeedleSteering-v0:
      policy: MlpPolicy
      learning_rate: 3.0e-4
      policy_kwargs: "dict(net_arch=[256, 256], activation_fn=nn.ReLU)"
      normalize: "{'norm_obs': False, 'norm_reward': True}"
      ...
      n_timesteps: 40000
      env_kwargs: {observation: goal, action_mode: increment}   # gym.make keywords

Keys are either run settings (:data:`RUN_KEYS`) or keyword arguments of the stable-baselines3
algorithm's constructor; anything else is rejected with the list of valid keys. The Zoo's string
forms are read without ``eval``: ``policy_kwargs`` as a ``dict(...)`` expression of literals and
``nn.<Activation>`` names, ``normalize`` as a dict literal, ``policy`` as a dotted class path of
:mod:`needlesim.networks`. ``normalize`` has the Zoo's meaning: ``true`` is VecNormalize's
defaults (observations *and* rewards), which needlesim refuses (see :func:`_normalize`).
``--set key=value`` overrides any key (dotted keys reach nested mappings, e.g.
``policy_kwargs.net_arch=[64,64]``).
"""

from __future__ import annotations

import ast
import copy
import inspect
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from needlesim.models import ALGORITHMS
from needlesim.training.paths import configs_dir
from needlesim.networks import ACTIVATIONS, CUSTOM_POLICIES

OFF_POLICY = frozenset({"sac", "ddpg"})
CONFIG_DIR = configs_dir()
ENV_ID = "needlesim/NeedleSteering-v0"

RUN_KEYS = frozenset(
    {
        "policy",
        "policy_kwargs",
        "n_timesteps",
        "n_envs",
        "observation",
        "her",
        "her_kwargs",
        "noise_type",
        "noise_std",
        "noise_kwargs",
        "env_kwargs",
        "normalize",
        "vector_env",
        "start_pool",
        "demonstrations",
    }
)
# Constructor arguments the trainer sets itself (from flags), never from the config.
RESERVED_KEYS = {
    "env": "built from --scenes/--split",
    "seed": "use --seed",
    "device": "use --device",
    "tensorboard_log": "written to <out>/tb",
    "verbose": "fixed by the trainer",
    "action_noise": "use noise_type / noise_std / noise_kwargs",
    "replay_buffer_class": "use her: true (or --her)",
    "replay_buffer_kwargs": "use her_kwargs",
    "rollout_buffer_class": "not configurable here",
    "rollout_buffer_kwargs": "not configurable here",
    "_init_setup_model": "internal",
}
NOISE_TYPES = ("normal", "ornstein-uhlenbeck")
POLICIES = ("MlpPolicy", "MultiInputPolicy", *CUSTOM_POLICIES)


class ConfigError(ValueError):
    """A configuration file, key or value is invalid (the message says which and why)."""


@dataclass(frozen=True)
class TrainConfig:
    """One algorithm's full training configuration (see ``needlesim/training/configs/<algo>.yaml``).

    ``hyperparams`` are passed verbatim to the SB3 constructor; the other fields are run settings.
    """

    algo: str
    env_id: str
    policy: str
    n_timesteps: int
    n_envs: int
    observation: str | None = None
    hyperparams: Mapping[str, Any] = field(default_factory=dict)
    policy_kwargs: Mapping[str, Any] = field(default_factory=dict)
    her: bool = False
    her_kwargs: Mapping[str, Any] = field(default_factory=dict)
    noise_type: str | None = None
    noise_std: float = 0.1
    noise_kwargs: Mapping[str, Any] = field(default_factory=dict)
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    normalize: Mapping[str, Any] = field(default_factory=dict)
    vector_env: bool = False
    start_pool: int = 0  # vector env only: starts drawn once per scene (needlesim.env.vector.VectorNeedleEnv)
    # Planner demonstrations (needlesim.training.demonstrations.DemoConfig fields); empty: none.
    demonstrations: Mapping[str, Any] = field(default_factory=dict)

    def to_mapping(self) -> dict[str, Any]:
        """The flat RL-Zoo mapping of this config (what :func:`config_from_mapping` reads)."""
        out: dict[str, Any] = {"policy": self.policy}
        out.update(copy.deepcopy(dict(self.hyperparams)))
        out["policy_kwargs"] = copy.deepcopy(dict(self.policy_kwargs))
        if self.noise_type is not None:
            out.update(noise_type=self.noise_type, noise_std=self.noise_std,
                       noise_kwargs=copy.deepcopy(dict(self.noise_kwargs)))
        out.update(n_timesteps=self.n_timesteps, n_envs=self.n_envs, observation=self.observation,
                   her=self.her, her_kwargs=copy.deepcopy(dict(self.her_kwargs)),
                   env_kwargs=copy.deepcopy(dict(self.env_kwargs)),
                   normalize=copy.deepcopy(dict(self.normalize)) if self.normalize else False)
        if self.vector_env:
            out["vector_env"] = True
        if self.start_pool:
            out["start_pool"] = self.start_pool
        if self.demonstrations:
            out["demonstrations"] = copy.deepcopy(dict(self.demonstrations))
        return out


# The config `python -m training.<algo>` uses without --config (the file name in CONFIG_DIR). SAC's
# default is sac_fast.yaml (issue 23's main job: the paper's networks, faster run settings);
# `--config paper` is sac.yaml, the paper's hyperparameters exactly.
DEFAULT_CONFIG_FILES = {"sac": "sac_fast.yaml", "ppo": "ppo.yaml", "ddpg": "ddpg.yaml"}


def default_config_path(algo: str) -> Path:
    """Path of the shipped YAML ``python -m training.<algo>`` uses by default ("sac", "ppo" or "ddpg")."""
    _check_algo(algo)
    return CONFIG_DIR / DEFAULT_CONFIG_FILES[algo]


def named_config_path(algo: str, name: str) -> Path | None:
    """A shipped config by name: ``paper`` is ``<algo>.yaml`` (the paper's hyperparameters, no
    demonstrations, RL-Zoo compatible), any other name ``<algo>_<name>.yaml`` (e.g. ``vector``,
    ``demos``); None when no such file ships."""
    _check_algo(algo)
    path = CONFIG_DIR / (f"{algo}.yaml" if name == "paper" else f"{algo}_{name}.yaml")
    return path if path.is_file() else None


def shipped_config_names(algo: str) -> list[str]:
    """The names :func:`named_config_path` knows for ``algo``."""
    return ["paper"] + sorted(p.stem[len(algo) + 1:] for p in CONFIG_DIR.glob(f"{algo}_*.yaml"))


def _zoo_dict_call(text: str, name: str) -> dict[str, Any]:
    """``"dict(a=1, f=nn.ReLU)"`` (the Zoo's ``policy_kwargs`` string) as a plain mapping, read with
    :mod:`ast` (no ``eval``): literal values, and ``nn.X`` / ``th.nn.X`` activations as their
    :data:`~needlesim.networks.ACTIVATIONS` name."""
    try:
        node = ast.parse(text.strip(), mode="eval").body
    except SyntaxError as exc:
        raise ConfigError(f"option {name!r}: cannot read {text!r}: {exc.msg}") from None
    if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args):
        raise ConfigError(f"option {name!r}: expected a mapping or a 'dict(key=value, ...)' string, got {text!r}")
    by_class = {cls.__name__: key for key, cls in reversed(list(ACTIVATIONS.items()))}
    out: dict[str, Any] = {}
    for keyword in node.keywords:
        value = keyword.value
        if isinstance(value, ast.Attribute):
            if value.attr not in by_class:
                raise ConfigError(f"option {name!r}: unknown activation {ast.unparse(value)!r}; "
                                  f"choose one of {sorted('nn.' + c for c in by_class)}")
            out[keyword.arg] = by_class[value.attr]
            continue
        try:
            out[keyword.arg] = ast.literal_eval(value)
        except ValueError:
            raise ConfigError(f"option {name!r}: {ast.unparse(value)!r} is not a literal") from None
    return out


def from_zoo(mapping: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of ``mapping`` with the RL Zoo's string forms turned into plain values (see the module
    docstring); plain mappings pass unchanged."""
    out = copy.deepcopy(dict(mapping))
    if isinstance(out.get("policy_kwargs"), str):
        out["policy_kwargs"] = _zoo_dict_call(out["policy_kwargs"], "policy_kwargs")
    if isinstance(out.get("normalize"), str):
        try:
            out["normalize"] = ast.literal_eval(out["normalize"])
        except (ValueError, SyntaxError):
            raise ConfigError(f"option 'normalize': cannot read {out['normalize']!r} as a dict literal") from None
    policy = out.get("policy")
    if isinstance(policy, str) and policy.startswith(("needlesim.networks.", "training.policies.")):
        out["policy"] = policy.rsplit(".", 1)[1]
    return out


def load_config(algo: str, path: str | Path | None = None, overrides: Sequence[str] = ()) -> TrainConfig:
    """Read ``path`` (default: the shipped YAML of ``algo``; a bare name such as ``paper`` is a shipped
    config, :func:`named_config_path`), apply ``key=value`` overrides, validate."""
    _check_algo(algo)
    path = Path(path) if path is not None else default_config_path(algo)
    if not path.is_file() and path.suffix == "" and len(path.parts) == 1:
        named = named_config_path(algo, str(path))
        if named is None:
            raise ConfigError(f"--config: {str(path)!r} is neither a file nor a shipped {algo} config "
                              f"(names: {', '.join(shipped_config_names(algo))})")
        path = named
    if not path.is_file():
        raise ConfigError(f"--config: file {str(path)!r} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"--config: {path} is not valid YAML: {exc}") from exc
    if not isinstance(data, dict) or len(data) != 1:
        raise ConfigError(f"--config: {path} must hold exactly one mapping 'env_id: {{options}}', got {type(data).__name__}")
    (env_id, mapping), = data.items()
    if not isinstance(mapping, dict):
        raise ConfigError(f"--config: {path}: the options under {env_id!r} must be a mapping")
    mapping = apply_overrides(from_zoo(mapping), overrides)
    return config_from_mapping(algo, str(env_id), mapping)


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``"a.b=value"`` into ``(["a", "b"], value)``; the value is read as YAML (``[64,64]``, ``1e-3``)."""
    if "=" not in text:
        raise ConfigError(f"--set: expected key=value, got {text!r}")
    key, raw = text.split("=", 1)
    keys = [k.strip() for k in key.split(".")]
    if not all(keys):
        raise ConfigError(f"--set: empty key in {text!r}")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set: cannot read the value of {text!r}: {exc}") from exc
    if isinstance(value, str):  # YAML 1.1 reads "3e-4" as a string
        try:
            value = float(value)
        except ValueError:
            pass
    return keys, value


def set_dotted(mapping: dict[str, Any], keys: Sequence[str], value: Any, what: str) -> None:
    """Set ``mapping[k0][k1]...[kn] = value`` in place, creating missing mappings (``what``
    names the setting in errors, e.g. ``--set 'a.b=1'``)."""
    node = mapping
    for k in keys[:-1]:
        child = node.get(k)
        if child is None:
            child = node[k] = {}
        if not isinstance(child, dict):
            raise ConfigError(f"{what}: {k!r} is {child!r}, not a mapping")
        node = child
    node[keys[-1]] = value


def apply_overrides(mapping: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Return a copy of ``mapping`` with every ``key=value`` of ``overrides`` applied."""
    out = copy.deepcopy(dict(mapping))
    for text in overrides:
        keys, value = parse_override(text)
        set_dotted(out, keys, value, f"--set {text!r}")
    return out


def constructor_keys(algo: str) -> frozenset[str]:
    """Keyword arguments of the SB3 algorithm's constructor that a config may set."""
    params = inspect.signature(ALGORITHMS[algo].__init__).parameters
    return frozenset(p for p in params if p != "self" and p not in RESERVED_KEYS)


def config_from_mapping(algo: str, env_id: str, mapping: Mapping[str, Any]) -> TrainConfig:
    """Validate a flat RL-Zoo mapping and build the :class:`TrainConfig`."""
    _check_algo(algo)
    m = from_zoo(mapping)
    allowed = constructor_keys(algo) | RUN_KEYS
    for key in m:
        if key in RESERVED_KEYS:
            raise ConfigError(f"option {key!r} cannot be set in the config: {RESERVED_KEYS[key]}")
        if key not in allowed:
            raise ConfigError(
                f"unknown option {key!r} for {algo.upper()}; valid options: {', '.join(sorted(allowed))}"
            )
    policy = m.pop("policy", "MlpPolicy")
    if policy not in POLICIES:
        raise ConfigError(f"option 'policy': {policy!r} is not one of {list(POLICIES)}")
    if policy in CUSTOM_POLICIES and algo != "ppo":
        raise ConfigError(f"option 'policy': {policy!r} is a PPO policy, not usable with {algo.upper()}")
    n_timesteps = _positive_int(m.pop("n_timesteps", None), "n_timesteps (--timesteps)")
    n_envs = _positive_int(m.pop("n_envs", 1), "n_envs (--n-envs)")
    her = m.pop("her", False)
    if not isinstance(her, bool):
        raise ConfigError(f"option 'her' must be true or false, got {her!r}")
    if her and algo not in OFF_POLICY:
        raise ConfigError(f"--her: Hindsight Experience Replay needs an off-policy algorithm (SAC, DDPG), not {algo.upper()}")
    noise_type = m.pop("noise_type", None)
    if noise_type is not None and noise_type not in NOISE_TYPES:
        raise ConfigError(f"option 'noise_type': {noise_type!r} is not one of {list(NOISE_TYPES)} (or null)")
    if noise_type is not None and algo not in OFF_POLICY:
        raise ConfigError(f"option 'noise_type': action noise applies to SAC/DDPG, not {algo.upper()}")
    noise_std = float(m.pop("noise_std", 0.1))
    if noise_std < 0:
        raise ConfigError(f"option 'noise_std' must be >= 0, got {noise_std}")
    policy_kwargs = _mapping(m.pop("policy_kwargs", None), "policy_kwargs")
    _check_policy_kwargs(policy_kwargs, policy)
    env_kwargs = _mapping(m.pop("env_kwargs", None), "env_kwargs")
    observation = m.pop("observation", None)
    if observation is None:  # the Zoo form: the observation mode is a gym.make keyword
        observation = env_kwargs.get("observation")
    if observation is not None and not isinstance(observation, str):
        raise ConfigError(f"option 'observation' (--observation) must be a name, got {observation!r}")
    normalize = _normalize(m.pop("normalize", False))
    vector_env = m.pop("vector_env", False)
    if not isinstance(vector_env, bool):
        raise ConfigError(f"option 'vector_env' must be true or false, got {vector_env!r}")
    if vector_env and her:
        raise ConfigError("option 'vector_env': the vector env has no goal-conditioned (HER) form; use her: false, "
                          "or HER on the Python envs (SAC: --config paper --her)")
    start_pool = m.pop("start_pool", 0)
    if isinstance(start_pool, bool) or not isinstance(start_pool, int) or start_pool < 0:
        raise ConfigError(f"option 'start_pool' must be an integer >= 0 (starts per scene; 0: off), got {start_pool!r}")
    if start_pool and not vector_env:
        raise ConfigError("option 'start_pool' needs vector_env: true (the Python envs draw every start afresh)")
    demonstrations = _mapping(m.pop("demonstrations", None), "demonstrations")
    if demonstrations:
        # lazy: the demonstrations module loads the planners (FCL, scipy), which a config check does not need
        from needlesim.training.demonstrations import DemoConfig

        try:
            DemoConfig.from_mapping(demonstrations)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"option 'demonstrations': {exc}") from None
        if her:
            raise ConfigError("option 'demonstrations': not with HER (the goal-conditioned env has other observations)")
    cfg = TrainConfig(
        algo=algo,
        normalize=normalize,
        env_id=env_id,
        policy=policy,
        n_timesteps=n_timesteps,
        n_envs=n_envs,
        observation=observation,
        her=her,
        her_kwargs=_mapping(m.pop("her_kwargs", None), "her_kwargs"),
        noise_type=noise_type,
        noise_std=noise_std,
        noise_kwargs=_mapping(m.pop("noise_kwargs", None), "noise_kwargs"),
        env_kwargs=env_kwargs,
        policy_kwargs=policy_kwargs,
        hyperparams=m,
        vector_env=vector_env,
        start_pool=start_pool,
        demonstrations=demonstrations,
    )
    _check_values(cfg)
    return cfg


def _normalize(value: Any) -> dict[str, Any]:
    """RL Zoo ``normalize``: false, or a VecNormalize mapping (``norm_reward``, ``clip_reward``); {} is off.

    ``true`` means what it means in the Zoo, VecNormalize's defaults: observations *and* rewards.
    needlesim does not normalise observations (its env already scales them, and a policy would then
    need the running statistics to act), so ``true`` is refused with the mapping to write instead.
    """
    if value is False or value is None:
        return {}
    if value is True:
        raise ConfigError("option 'normalize': true means observations and rewards (RL Zoo, VecNormalize "
                          "defaults), but norm_obs is not supported; write "
                          "normalize: \"{'norm_obs': False, 'norm_reward': True}\" for rewards only")
    if not isinstance(value, dict):
        raise ConfigError(f"option 'normalize' must be true, false or a mapping, got {value!r}")
    allowed = {"norm_obs", "norm_reward", "clip_reward"}
    unknown = sorted(set(value) - allowed)
    if unknown:
        raise ConfigError(f"option 'normalize': unknown keys {unknown}; valid: {sorted(allowed)}")
    if value.get("norm_obs", False):
        raise ConfigError("option 'normalize': norm_obs is not supported (the env already scales its "
                          "observations; a trained model would then need the running statistics to act)")
    return {"norm_obs": False, "norm_reward": bool(value.get("norm_reward", True)),
            **({"clip_reward": float(value["clip_reward"])} if "clip_reward" in value else {})}


def _check_algo(algo: str) -> None:
    if algo not in ALGORITHMS:
        raise ConfigError(f"unknown algorithm {algo!r}; choose one of {sorted(ALGORITHMS)}")


def _positive_int(value: Any, name: str) -> int:
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise ConfigError(f"{name} must be a positive integer, got {value!r}")
    return value


def _mapping(value: Any, name: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(f"option {name!r} must be a mapping, got {value!r}")
    return copy.deepcopy(value)


def _check_policy_kwargs(kwargs: Mapping[str, Any], policy: str) -> None:
    names = []
    if "activation_fn" in kwargs:
        names.append(kwargs["activation_fn"])
    for key in ("pi_activations", "vf_activations"):
        if key in kwargs:
            if policy not in CUSTOM_POLICIES:
                raise ConfigError(f"policy_kwargs.{key} needs policy PaperMlpPolicy, not {policy}")
            names.extend(kwargs[key])
    for name in names:
        if not isinstance(name, str) or name.lower() not in ACTIVATIONS:
            raise ConfigError(f"policy_kwargs: unknown activation {name!r}; choose one of {sorted(ACTIVATIONS)}")


def _check_values(cfg: TrainConfig) -> None:
    h = cfg.hyperparams
    checks = {
        "learning_rate": lambda v: isinstance(v, (int, float)) and v > 0,
        "batch_size": lambda v: isinstance(v, int) and v > 0,
        "buffer_size": lambda v: isinstance(v, int) and v > 0,
        "learning_starts": lambda v: isinstance(v, int) and v >= 0,
        "n_steps": lambda v: isinstance(v, int) and v > 0,
        "n_epochs": lambda v: isinstance(v, int) and v > 0,
        "gamma": lambda v: isinstance(v, (int, float)) and 0 < v <= 1,
        "gae_lambda": lambda v: isinstance(v, (int, float)) and 0 <= v <= 1,
        "tau": lambda v: isinstance(v, (int, float)) and 0 < v <= 1,
        "clip_range": lambda v: isinstance(v, (int, float)) and v > 0,
    }
    for key, ok in checks.items():
        if key in h and (isinstance(h[key], bool) or not ok(h[key])):
            raise ConfigError(f"option {key!r}: invalid value {h[key]!r}")
