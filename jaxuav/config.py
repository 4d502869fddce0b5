"""Typed, frozen training configuration: defaults, TOML files, `key=value` overrides, validation.

Every key is a field below; `env.<name>` keys set the environment (shape integers and any
scalar or tuple field of `EnvParams`). All problems are collected and reported together, each
naming its key and what is allowed, before anything is compiled.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import json
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from jaxuav.env.types import EnvParams

ENV_SHAPE_KEYS = ("num_uavs", "num_obstacles", "grid_size", "num_neighbours",
                  "num_obstacles_observed", "patch_half", "num_rays")
ENV_KEYS = ENV_SHAPE_KEYS + ("scenario",)
# Where a run computes, not what: a resumed run may change them (`--resume RUN devices=N`).
PLACEMENT_KEYS = ("devices",)


@dataclass(frozen=True)
class EnvConfig:
    """The environment: array shapes (ints) and physical parameters (see `EnvParams`)."""

    num_uavs: int = 4
    num_obstacles: int = 8
    grid_size: int = 20
    num_neighbours: int = 3
    num_obstacles_observed: int = 3
    patch_half: int = 2
    num_rays: int = 16  # horizontal range rays (0: none)
    # A named scenario (jaxuav.make): its shapes and params are the defaults of the keys here.
    scenario: str = "UAV-v0"
    # EnvParams overrides, e.g. {"max_steps": 100, "reward_weights": [1, 1, 0]}.
    params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Config:
    """One training run. Defaults: the paper's Table 1 where it gives a value (see configs/)."""

    # Run.
    seed: int = 0
    num_seeds: int = 1  # independent seeds trained in one program
    seed_mode: Literal["auto", "vmap", "map", "sequential"] = "auto"  # auto: sequential on
    #   CPU (host loop over seeds, one compiled single-seed program), vmap on GPU
    # Devices the envs are laid over (one program, data parallel: each device steps and learns
    #   from num_envs / devices envs; gradients are averaged across them inside the update).
    #   auto: every local device. Placement only: a run may resume on another count.
    devices: int | Literal["auto"] = 1
    total_timesteps: int = 2_000_000  # env steps per seed (one env step moves all UAVs)
    num_envs: int = 16  # rollout threads
    num_steps: int = 200  # rollout length per update (steps per env)

    # Networks (paper Fig. 4, Table 1).
    critic: Literal["centralised", "local"] = "centralised"
    rnn: Literal["both", "actor", "critic", "none"] = "both"
    cell: Literal["lstm", "gru"] = "lstm"
    fc_size: int = 128
    rnn_size: int = 64
    activation: Literal["relu", "tanh"] = "relu"
    init_log_std: float = -0.5

    # PPO.
    lr: float = 1e-3
    anneal_lr: bool = True
    update_epochs: int = 4
    num_minibatches: int = 4  # minibatches of whole training sequences (never split in time)
    chunk_length: int = 10  # steps per recurrent training sequence (stored hidden state at
    #   each chunk start, as in MAPPO); 0: the whole rollout
    gamma: float = 0.99  # discount
    gae_lambda: float = 0.95
    clip_eps: float = 0.2  # policy ratio clip (tau in eq. 5)
    value_clip_eps: float = 0.2  # value clip (epsilon in eq. 6)
    ent_coef: float = 0.0  # sigma in eq. 5 (the paper: 0.1, see configs/paper.toml)
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    normalize_advantages: bool = True

    # Reward weights (paper eqs. 10-13). fixed: train for env.reward_weights only. conditioned:
    #   every episode draws its own ω (alpha, beta, gamma) from weights_distribution; actor and
    #   critic read ω, the critic has one value per reward component, the advantage is ω·A.
    weights: Literal["fixed", "conditioned"] = "fixed"
    weights_distribution: Literal["dirichlet", "box"] = "dirichlet"
    weights_concentration: float = 1.0  # Dirichlet concentration; 1.0: uniform on the simplex
    weights_low: tuple = ()  # box: lower bounds, one per reward component
    weights_high: tuple = ()  # box: upper bounds
    value_head: Literal["auto", "scalar", "vector"] = "auto"  # auto: vector when conditioned

    # Safety filter (jaxuav.safety). off: none; eval: the trained policy flies through it when
    #   evaluated and exported; train: also in every training rollout (the filter is then part
    #   of the env PPO learns in). Evaluation reports with and without it in every case.
    shield: Literal["off", "eval", "train"] = "eval"
    shield_braking: float = 0.5  # fraction of env.max_accel the filter counts on to brake
    shield_ground_margin: float = 2.0  # m
    shield_ceiling_margin: float = 1.0  # m
    shield_obstacle_margin: float = 1.5  # m beyond obstacle radius + uav_radius
    shield_top_margin: float = 2.0  # m above the top of an obstacle the UAV is over
    shield_top_clearance: float = 2.0  # m
    shield_uav_margin: float = 2.0  # m beyond env.collision_distance
    shield_escape: float = 1.0  # 1/s, speed away per metre inside a margin
    shield_iterations: int = 3  # projection sweeps

    # Host loop.
    updates_per_chunk: int = 25  # updates per compiled call between progress/log/checkpoints
    checkpoint_every: int = 100  # updates between checkpoints (and always at the end)
    keep_checkpoints: int = 3
    debug_checks: bool = False  # check every op for NaN/inf inside the compiled step (slow)
    tensorboard: bool = False  # also write the metrics as TensorBoard scalars (extra: tensorboard)

    env: EnvConfig = field(default_factory=EnvConfig)

    # ------------------------------------------------------------------------- derived sizes
    @property
    def num_updates(self) -> int:
        return self.total_timesteps // (self.num_envs * self.num_steps)

    @property
    def env_steps_per_update(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def sequence_length(self) -> int:
        """Steps per recurrent training sequence (chunk_length, or the whole rollout)."""
        return self.chunk_length or self.num_steps

    @property
    def num_sequences(self) -> int:
        """Training sequences per update: every env's rollout cut into chunks."""
        return self.num_envs * (self.num_steps // max(self.sequence_length, 1))

    @property
    def vector_critic(self) -> bool:
        """One value per reward component (trained on per-component returns)."""
        return self.value_head == "vector" or (self.value_head == "auto"
                                               and self.weights == "conditioned")

    def shield_params(self):
        """`jaxuav.safety.ShieldParams` of the shield_* keys."""
        from jaxuav.safety import ShieldParams

        return ShieldParams(**{f.name: getattr(self, f"shield_{f.name}")
                               for f in dataclasses.fields(ShieldParams)})

    def to_dict(self) -> dict:
        """Nested dict of JSON values (tuples as lists), as config.json and checkpoints hold it."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    def env_params(self) -> EnvParams:
        """EnvParams with this config's overrides (lists become tuples or arrays)."""
        import jax.numpy as jnp

        values, defaults = {}, EnvParams()
        for k, v in self.env.params.items():
            default = getattr(defaults, k)
            values[k] = jnp.asarray(v, jnp.float32) if hasattr(default, "shape") else (
                tuple(float(x) for x in v) if isinstance(default, tuple) else v)
        return EnvParams(**values)


class ConfigError(ValueError):
    """Raised with every problem found in a configuration, one per line."""

    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__("invalid configuration:\n  - " + "\n  - ".join(problems))


# ------------------------------------------------------------------------------ key handling
@functools.lru_cache(maxsize=None)
def _fields(cls) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _param_fields() -> dict[str, Any]:
    """{EnvParams field: default value} (a copy: the defaults are made once per process)."""
    return dict(_param_defaults())


@functools.lru_cache(maxsize=None)
def _param_defaults() -> dict[str, Any]:
    defaults = EnvParams()
    return {f.name: getattr(defaults, f.name) for f in dataclasses.fields(EnvParams)}


def all_keys() -> list[str]:
    top = [k for k in _fields(Config) if k != "env"]
    env = [f"env.{k}" for k in ENV_KEYS] + [f"env.{k}" for k in _param_fields()]
    return top + env


def _unknown(key: str) -> str:
    close = difflib.get_close_matches(key, all_keys(), n=1, cutoff=0.6)
    hint = f"; did you mean '{close[0]}'?" if close else "; run with --help-config to list keys"
    return f"{key}: unknown key{hint}"


def _check_type(key: str, value: Any, hint: Any) -> tuple[Any, str | None]:
    """Coerce `value` to the field type `hint`; return (value, problem or None)."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):  # e.g. int | Literal["auto"]
        options = typing.get_args(hint)
        for option in options:
            checked, problem = _check_type(key, value, option)
            if problem is None:
                return checked, None
        names = {int: "an integer", float: "a number", bool: "true or false"}
        wanted = " or ".join(", ".join(map(repr, typing.get_args(o)))
                             if typing.get_origin(o) is Literal else names.get(o, o.__name__)
                             for o in options)
        return value, f"{key}: expected {wanted}, got {value!r}"
    if origin is Literal:
        allowed = typing.get_args(hint)
        if value not in allowed:
            return value, f"{key}: {value!r} is not allowed; choose one of {', '.join(allowed)}"
        return value, None
    if hint is bool:
        if isinstance(value, bool):
            return value, None
        return value, f"{key}: expected true or false, got {value!r}"
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value), None
            return value, f"{key}: expected an integer, got {value!r}"
        return value, None
    if hint is tuple:
        if not isinstance(value, (list, tuple)) or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
            return value, f"{key}: expected a list of numbers, got {value!r}"
        if not all(math.isfinite(x) for x in value):
            return value, f"{key}: every entry must be a finite number, got {value!r}"
        return tuple(float(x) for x in value), None
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return value, f"{key}: expected a number, got {value!r}"
        if not math.isfinite(value):
            return value, f"{key}: must be a finite number, got {value!r}"
        return float(value), None
    return value, None


def _parse_override(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise ConfigError([f"{text}: overrides are key=value (e.g. lr=3e-4 env.num_uavs=8)"])
    key, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare word, e.g. critic=local
    return key.strip(), value


def _flatten(tree: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict) and not (prefix == "env." and k == "params"):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def build(values: dict[str, Any]) -> Config:
    """Config from flat `{"lr": 1e-3, "env.num_uavs": 8, ...}`; raises ConfigError."""
    problems: list[str] = []
    values = _with_scenario_defaults(values, problems)
    top_fields, env_fields, param_defaults = _fields(Config), _fields(EnvConfig), _param_fields()
    top, env, params = {}, {}, {}
    for key, value in values.items():
        if key.startswith("env."):
            name = key[4:]
            if name == "params" and isinstance(value, dict):  # a saved config's nested form
                for pk, pv in value.items():
                    values_key = f"env.{pk}"
                    if pk not in param_defaults:
                        problems.append(_unknown(values_key))
                    else:
                        params[pk] = pv
            elif name in ENV_KEYS:
                value, problem = _check_type(key, value, env_fields[name])
                if problem:
                    problems.append(problem)
                else:
                    env[name] = value
            elif name in param_defaults:
                params[name] = value
            else:
                problems.append(_unknown(key))
        elif key in top_fields and key != "env":
            value, problem = _check_type(key, value, top_fields[key])
            if problem:
                problems.append(problem)
            else:
                top[key] = value
        else:
            problems.append(_unknown(key))
    param_problems = _check_params(params, param_defaults)
    problems += param_problems
    if param_problems:  # keep only well-typed params so the range checks can still run
        params = {k: v for k, v in params.items() if not _check_params({k: v}, param_defaults)}
    # Ill-typed values were dropped above, so the range checks see the rest and every
    # problem is reported in one go.
    config = Config(**top, env=EnvConfig(**env, params=params))
    problems += validate(config)
    if problems:
        raise ConfigError(problems)
    return config


def _with_scenario_defaults(values: dict[str, Any], problems: list[str]) -> dict[str, Any]:
    """values, with the shapes and params of the named scenario (env.scenario) as defaults."""
    from jaxuav import registry

    name = values.get("env.scenario", EnvConfig.scenario)
    if name not in registry.uav_scenario_names():
        problems.append(f"env.scenario: {name!r} is not a UAV scenario; choose one of "
                        f"{', '.join(registry.uav_scenario_names())}")
        return {k: v for k, v in values.items() if k != "env.scenario"}
    saved_params = values.get("env.params", {}) if isinstance(values.get("env.params"),
                                                              dict) else {}
    defaults = {k: v for k, v in registry.config_defaults(name).items()
                if k[4:] not in saved_params}
    return {**defaults, **values}


def _check_params(params: dict, defaults: dict) -> list[str]:
    problems = []
    for name, value in params.items():
        key, default = f"env.{name}", defaults[name]
        if isinstance(default, tuple) or hasattr(default, "shape"):
            size = len(default) if isinstance(default, tuple) else default.shape[0]
            ok = isinstance(value, (list, tuple)) and len(value) == size and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
            if not ok:
                problems.append(f"{key}: expected a list of {size} numbers, got {value!r}")
            elif not all(math.isfinite(x) for x in value):
                problems.append(f"{key}: every entry must be a finite number, got {value!r}")
        elif isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                problems.append(f"{key}: expected an integer, got {value!r}")
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            problems.append(f"{key}: expected a number, got {value!r}")
        elif not math.isfinite(value):
            problems.append(f"{key}: must be a finite number, got {value!r}")
    return problems


def validate(c: Config) -> list[str]:
    """Range and consistency checks; every problem names its key."""
    p = []

    def need(ok: bool, msg: str):
        if not ok:
            p.append(msg)

    for key in ("num_envs", "num_steps", "num_seeds", "update_epochs", "num_minibatches",
                "fc_size", "rnn_size", "updates_per_chunk", "checkpoint_every",
                "keep_checkpoints", "total_timesteps"):
        need(getattr(c, key) >= 1, f"{key}: must be >= 1, got {getattr(c, key)}")
    need(c.seed >= 0, f"seed: must be >= 0, got {c.seed}")
    need(c.devices == "auto" or c.devices >= 1,
         f"devices: must be >= 1 or \"auto\", got {c.devices}")
    need(c.lr > 0, f"lr: must be > 0, got {c.lr}")
    need(0 < c.gamma <= 1, f"gamma: the discount must be in (0, 1], got {c.gamma}")
    need(0 <= c.gae_lambda <= 1, f"gae_lambda: must be in [0, 1], got {c.gae_lambda}")
    need(c.clip_eps > 0, f"clip_eps: must be > 0, got {c.clip_eps}")
    need(c.value_clip_eps > 0, f"value_clip_eps: must be > 0, got {c.value_clip_eps}")
    need(c.ent_coef >= 0, f"ent_coef: must be >= 0, got {c.ent_coef}")
    need(c.vf_coef > 0, f"vf_coef: must be > 0, got {c.vf_coef}")
    need(c.max_grad_norm > 0, f"max_grad_norm: must be > 0, got {c.max_grad_norm}")
    need(c.chunk_length >= 0, f"chunk_length: must be >= 0 (0: the whole rollout), "
                              f"got {c.chunk_length}")
    chunks_ok = c.num_steps >= 1 and c.chunk_length >= 0
    if chunks_ok and c.chunk_length and c.num_steps % c.chunk_length:
        chunks_ok = False
        p.append(f"chunk_length: {c.chunk_length} does not divide num_steps={c.num_steps}; use "
                 f"a divisor of {c.num_steps}, or 0 for the whole rollout")
    if chunks_ok and c.num_envs >= 1 and c.num_minibatches >= 1 \
            and c.num_sequences % c.num_minibatches:
        p.append(f"num_minibatches: {c.num_minibatches} does not divide the "
                 f"{c.num_sequences} training sequences per update (num_envs={c.num_envs} x "
                 f"{c.num_sequences // c.num_envs} chunks of {c.sequence_length} steps; "
                 f"minibatches are whole sequences); use a divisor of {c.num_sequences}")
    if c.num_envs >= 1 and c.num_steps >= 1 and c.total_timesteps < c.num_envs * c.num_steps:
        p.append(f"total_timesteps: {c.total_timesteps} is less than one update "
                 f"(num_envs x num_steps = {c.num_envs * c.num_steps})")
    p += _validate_weights(c)
    need(c.shield_iterations >= 1, f"shield_iterations: must be >= 1, got {c.shield_iterations}")
    if c.shield != "off":
        try:
            env_params = c.env_params()
        except (TypeError, ValueError):  # ill-formed env params are reported on their own
            env_params = None
        if env_params is not None:
            p += c.shield_params().problems(env_params)
    e = c.env
    need(e.num_uavs >= 1, f"env.num_uavs: must be >= 1, got {e.num_uavs}")
    for key in ("num_obstacles", "num_neighbours", "num_obstacles_observed", "patch_half",
                "num_rays"):
        need(getattr(e, key) >= 0, f"env.{key}: must be >= 0, got {getattr(e, key)}")
    need(e.grid_size >= 1, f"env.grid_size: must be >= 1, got {e.grid_size}")
    prm = e.params
    if "max_steps" in prm:
        need(prm["max_steps"] >= 1, f"env.max_steps: episode length must be >= 1, "
                                    f"got {prm['max_steps']}")
    if "reward_weights" in prm and len(prm["reward_weights"]) == 3:
        w = prm["reward_weights"]
        need(all(x >= 0 for x in w) and any(x > 0 for x in w),
             f"env.reward_weights: (alpha, beta, gamma) must be >= 0 and not all zero, got {w}")
    for key in ("dt", "arena_size", "ceiling", "max_accel", "max_speed_h", "max_speed_v",
                "sensing_radius", "arrival_radius", "collision_distance", "safe_distance"):
        if key in prm:
            need(prm[key] > 0, f"env.{key}: must be > 0, got {prm[key]}")
    if "wind_std" in prm:
        need(prm["wind_std"] >= 0, f"env.wind_std: must be >= 0, got {prm['wind_std']}")
    return p


NUM_REWARD_COMPONENTS = 3  # UAVEnv's (time, safety, coverage)


def _validate_weights(c: Config) -> list[str]:
    p = []
    if c.weights_concentration <= 0:
        p.append(f"weights_concentration: must be > 0, got {c.weights_concentration}")
    if c.weights == "conditioned" and c.weights_distribution == "box":
        r = NUM_REWARD_COMPONENTS
        low, high = c.weights_low, c.weights_high
        if len(low) != r or len(high) != r:
            p.append(f"weights_low, weights_high: the box needs {r} lower and {r} upper bounds "
                     f"(time, safety, coverage), got {list(low)} and {list(high)}")
        elif not all(0 <= a <= b for a, b in zip(low, high)) or not any(b > 0 for b in high):
            p.append(f"weights_low, weights_high: need 0 <= low <= high and some high > 0, got "
                     f"{list(low)} and {list(high)}")
    return p


# ------------------------------------------------------------------------------ entry points
SHIPPED = Path(__file__).parent / "configs"  # the configs shipped with the package


def shipped_configs() -> list[str]:
    return sorted(p.stem for p in SHIPPED.glob("*.toml"))


def load(path: str | Path | None = None, overrides: list[str] | tuple = ()) -> Config:
    """Defaults, then the TOML (or saved JSON) file at `path` (or a shipped config by name,
    e.g. "paper"), then `key=value` overrides."""
    values: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        if not path.exists() and str(path) in shipped_configs():
            path = SHIPPED / f"{path}.toml"
        if not path.exists():
            raise ConfigError([f"--config: file {path} does not exist (shipped configs: "
                               f"{', '.join(shipped_configs())})"])
        text = path.read_text()
        try:
            tree = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
        except (tomllib.TOMLDecodeError, json.JSONDecodeError) as err:
            raise ConfigError([f"--config: {path} is not valid {path.suffix[1:]}: {err}"])
        values.update(_flatten(tree))
    for text in overrides:
        key, value = _parse_override(text)
        values[key] = value
    return build(values)


def override(config: Config, overrides: list[str] | tuple) -> Config:
    """`config` with `key=value` overrides applied and validated like any other config."""
    values = _flatten(config.to_dict())
    for text in overrides:
        key, value = _parse_override(text)
        values[key] = value
    return build(values)


def from_dict(tree: dict) -> Config:
    """Config from the nested dict of `Config.to_dict()` (e.g. a run's saved config.json)."""
    return build(_flatten(tree))


def describe() -> str:
    """Every key with its default, for `--help-config`."""
    defaults = _flatten(Config().to_dict())
    lines = [f"{k} = {json.dumps(defaults[k])}" for k in all_keys() if k in defaults]
    params = _param_fields()
    lines += [f"env.{k} = {json.dumps(_jsonable(v))}  (EnvParams)" for k, v in params.items()]
    return "\n".join(lines)


def _jsonable(v: Any) -> Any:
    return v.tolist() if hasattr(v, "tolist") else v
