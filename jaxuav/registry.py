"""Registered envs: `jaxuav.make("UAV-v0", **kwargs) -> (env, params)`, and what each id brings.

In the spirit of `gymnax.make`, `jumanji.make` and `jaxmarl.make`: an id gives an env (its
constructor's keyword arguments fix array shapes) and its params (physics, reward). A config
names its env with `env.id`; its other `env.*` keys are the env's own keyword arguments and
params fields, checked by the env itself (see `jaxuav.config.env_section`).

An `EnvSpec` says, besides how to make the env, everything the layers above need and that
only the env knows: how to report an episode (`report`), how to draw episodes (`viewer`), the
safety filter that fits it (`shield`), and its non-learning planners (`planners`). A new env
is one `register(EnvSpec(...))` line here (or in the user's own code, before the config that
names it is loaded).
"""

from __future__ import annotations

import functools
import importlib
import inspect
import json
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

from jaxuav.envs.rendezvous import RendezvousEnv
from jaxuav.envs.uav import UAVEnv
from jaxuav.envs.uav.envelope import EnvelopeUAVEnv


@dataclass(frozen=True)
class EnvSpec:
    """One registered env.

    make(**kwargs) -> env of the contract; kwargs: this id's constructor keyword arguments (the
    rest keep make's defaults); params: the params values that differ from env.default_params.
    report(stats, env, params) -> {name: value}: env-specific entries of an episode report,
    beside the generic ones (`jaxuav.evaluation.summary`); None: generic only.
    viewer: "module:function" of `draw(episodes, env, params, out, label)`, which writes
    pictures of recorded episodes [(traj, final state, title)] into the folder out; None: the
    env has no viewer.
    side_by_side: "module:function" of `draw(episodes, params, path, title)`, which writes one
    picture of a few recorded episodes of one scenario side by side (e.g. one policy at
    contrasting reward weights); None: the env has none.
    shield: "module:object" of the env's safety filter, an object with `wrap(env, settings)`
    (the env with the filter in front of its actions), `apply(env, params, settings, obs,
    action)` (one step's actions filtered) and `rates(stats)` (how often it acted); None: no
    filter fits the env.
    planners: {name: "module:function" of `policy(env, params)`, which gives a policy_fn of
    `rollout_stats`, or (policy_fn, its initial carry) for a planner with a state}:
    non-learning planners that evaluation flies on the same scenarios as the learned policy.
    The references are strings, imported on use: the registry sits below the layers they
    live in (and below plotting libraries).
    agents_key: the constructor keyword that sets the number of agents (None: fixed).
    """

    id: str
    make: Callable[..., Any]
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    params: Mapping[str, Any] = field(default_factory=dict)
    about: str = ""
    report: Callable[..., dict] | None = None
    viewer: str | None = None
    side_by_side: str | None = None
    shield: str | None = None
    planners: Mapping[str, str] = field(default_factory=dict)
    agents_key: str | None = "num_agents"

    def constructor_defaults(self) -> dict[str, Any]:
        """{keyword: value} of every constructor argument: this id's, else make's default."""
        signature = inspect.signature(self.make)
        defaults = {k: p.default for k, p in signature.parameters.items()
                    if p.default is not inspect.Parameter.empty}
        return {**defaults, **self.kwargs}

    def make_env(self, **kwargs) -> tuple[Any, Any]:
        """(env, params): the env with kwargs over this id's, and this id's params."""
        env = self.make(**{**self.kwargs, **kwargs})
        params = env.default_params
        if self.params:
            params = params.replace(**as_param_values(params, self.params))
        return env, params


def load_member(reference: str):
    """The object a "module:name" reference of a spec (viewer, shield, planner) names."""
    module, name = reference.split(":")
    return getattr(importlib.import_module(module), name)


def as_param_values(params: Any, values: Mapping[str, Any]) -> dict:
    """Lists and tuples become arrays where the params hold arrays (e.g. wind_mean), tuples
    where they hold tuples."""
    import jax.numpy as jnp

    out = {}
    for k, v in values.items():
        default = getattr(params, k)
        if hasattr(default, "shape"):
            out[k] = jnp.asarray(v, jnp.float32)
        elif isinstance(default, tuple):
            out[k] = tuple(float(x) for x in v)
        else:
            out[k] = v
    return out


_SPECS: dict[str, EnvSpec] = {}


def register(spec: EnvSpec) -> EnvSpec:
    """Add `spec` under its id (an id registered twice is refused: ids name results)."""
    if spec.id in _SPECS and _SPECS[spec.id] != spec:
        raise ValueError(f"env id {spec.id!r} is already registered")
    _SPECS[spec.id] = spec
    return spec


def ids() -> list[str]:
    return list(_SPECS)


def spec(env_id: str) -> EnvSpec:
    if env_id not in _SPECS:
        raise KeyError(f"unknown env id {env_id!r}; choose one of {', '.join(_SPECS)}")
    return _SPECS[env_id]


def make(env_id: str = "UAV-v0", **kwargs) -> tuple[Any, Any]:
    """(env, params) of a registered id; keyword arguments override its constructor's."""
    return spec(env_id).make_env(**kwargs)


def make_from(env_section) -> tuple[Any, Any]:
    """(env, params) of a config's env section (`jaxuav.config.EnvConfig`: id, kwargs,
    params overrides).

    Made once per process for equal sections: configs are built and checked by the hundred
    (an experiment rebuilds its cell list after every cell) and an env's params cost
    milliseconds of eager array work each time. Envs and params are immutable values and an
    id is never registered twice, so the same section always gives equal ones."""
    try:
        key = (json.dumps(env_section.kwargs, sort_keys=True),
               json.dumps(env_section.params, sort_keys=True))
    except TypeError:  # a value JSON cannot say (a section not from a config): made anew
        return _make_from(env_section.id, env_section.kwargs, env_section.params)
    return _made(env_section.id, *key)


@functools.lru_cache(maxsize=256)
def _made(env_id: str, kwargs: str, params: str) -> tuple[Any, Any]:
    return _make_from(env_id, json.loads(kwargs), json.loads(params))


def _make_from(env_id: str, kwargs: dict, overrides: dict) -> tuple[Any, Any]:
    env, params = spec(env_id).make_env(**kwargs)
    if overrides:
        params = params.replace(**as_param_values(params, overrides))
    return env, params


def make_env(config) -> Any:
    """The env of a `Config` (its params: `config.env_params()`)."""
    return make_from(config.env)[0]


def shield_of(env_id: str):
    """The safety filter that fits the env of `env_id` (see `EnvSpec.shield`), or None."""
    reference = spec(env_id).shield
    return None if reference is None else load_member(reference)


# ------------------------------------------------------------------------------ the envs
def _uav_report(stats, env, params):
    from jaxuav.envs.uav.summary import report

    return report(stats, env, params)


def _simple_spread(num_agents: int = 3, num_landmarks: int = 3, local_ratio: float = 0.5,
                   action_type: str = "Continuous", time_limit: str = "truncate"):
    """JaxMARL's MPE simple_spread on the contract, with continuous actions or ("Discrete")
    its 5 discrete moves; time_limit "terminate": its 26-step limit ends an episode as a
    termination (the fixed-horizon task, as JaxMARL's baselines train it), "truncate": values
    bootstrap past it."""
    from jaxuav.adapters.jaxmarl import make_jaxmarl

    if action_type not in ("Continuous", "Discrete"):
        raise ValueError(f"action_type: {action_type!r} is not one of Continuous, Discrete")
    return make_jaxmarl("MPE_simple_spread_v3", time_limit=time_limit,
                        action_type=action_type, num_agents=num_agents,
                        num_landmarks=num_landmarks, local_ratio=local_ratio)


_UAV = dict(make=UAVEnv, report=_uav_report, viewer="jaxuav.envs.uav.viewer:draw_episodes",
            side_by_side="jaxuav.envs.uav.viewer:plot_side_by_side",
            shield="jaxuav.envs.uav.safety:UAV_SHIELD",
            planners={"reference": "jaxuav.baselines.reference:reference_policy"},
            agents_key="num_uavs")

register(EnvSpec("UAV-v0", **_UAV, about="the default: 4 UAVs, 8 obstacles, calm air"))
register(EnvSpec("UAV-dense-v0", **_UAV, kwargs={"num_obstacles": 16},
                 about="16 obstacles in the same band: narrower gaps"))
register(EnvSpec("UAV-windy-v0", **_UAV, params={"wind_std": 1.0, "wind_mean": (0.3, 0.0, 0.0)},
                 about="gusts of 1 m/s^2 per step and a steady cross-wind"))
register(EnvSpec("UAV-8-v0", **_UAV, kwargs={"num_uavs": 8}, about="8 UAVs"))
register(EnvSpec("UAV-reduced-sensing-v0", **_UAV, kwargs={"num_rays": 0},
                 params={"sensing_radius": 20.0},
                 about="no range rays and a 20 m sensing radius"))
# A world that moves: three intruders (radius 4-6 m, up to the ceiling, 3-6 m/s) crossing the
# corridor within 30 degrees of the y axis, bouncing off its ends and the arena's sides.
register(EnvSpec("UAV-dynamic-v0", **_UAV, kwargs={"num_intruders": 3},
                 about="3 intruders (4-6 m, 3-6 m/s) crossing the corridor"))
# Sensors that fail (the faults of `EnvParams`): GPS-like 1 m and 0.3 m/s on the own state,
# 1 m and 0.5 m/s on the neighbours, 1 m on the obstacles, 1 m on the rays, and each
# neighbour slot, obstacle slot and ray dropped with probability 0.3 per step (flagged).
NOISY = {"noise_own_pos": 1.0, "noise_own_vel": 0.3, "noise_neighbour_pos": 1.0,
         "noise_neighbour_vel": 0.5, "noise_obstacle_pos": 1.0, "noise_obstacle_vel": 0.5,
         "noise_ray": 1.0, "dropout_neighbour": 0.3, "dropout_obstacle": 0.3,
         "dropout_ray": 0.3}
register(EnvSpec("UAV-noisy-v0", **_UAV, kwargs={"sensor_faults": True}, params=NOISY,
                 about="sensor noise and 30% dropout of every slot and ray"))
# Both, with what the UAVs see cut to intermittent glimpses: the intruders of UAV-dynamic-v0,
# the noise of UAV-noisy-v0 with half of all returns dropped, and an observation 2 steps
# (1 s) old.
register(EnvSpec("UAV-dynamic-noisy-v0", **_UAV,
                 kwargs={"num_intruders": 3, "sensor_faults": True, "max_delay": 2},
                 params={**NOISY, "dropout_neighbour": 0.5, "dropout_obstacle": 0.5,
                         "dropout_ray": 0.5, "obs_delay": 2},
                 about="intruders, noise, 50% dropout and a 1 s old observation"))
# The Holybro X500's envelope (benchmarks/identify_x500.py reads it from crazyflow's so_rpy
# model: 2.28 kg, 4 x 12.13 N of thrust = 21.28 m/s^2, 4 x 1 N = 1.75 m/s^2 at the least;
# its acceleration rises after a 0.09-0.10 s dead time with a 0.12-0.13 s time constant), with
# the ranges a policy is trained across: up to 10% less thrust (battery sag), response times of
# 0.1-0.35 s (the fit's dead time and lag together, and slower), a thrust gain off by up to 10%
# (crazyflow identifies the X500's at 0.91), unmodelled drag up to 0.05 /s, a steady wind up
# to 0.5 m/s^2; 45 deg of tilt (PX4's MPC_TILTMAX_AIR default); commands limited to 4 m/s^2
# by norm (the default envelope's per-axis limit).
X500 = {"accel_norm_limit": 4.0, "thrust_accel": (19.15, 21.28), "min_thrust_accel": 1.75,
        "max_tilt_deg": 45.0, "response_time": (0.1, 0.35), "drag": (0.0, 0.05),
        "thrust_gain": (0.9, 1.1), "wind_speed": (0.0, 0.5)}
register(EnvSpec("UAV-x500-v0", **{**_UAV, "make": EnvelopeUAVEnv}, params=X500,
                 about="the X500's flight envelope (thrust, tilt, lag) randomised per episode"))
register(EnvSpec("Rendezvous-v0", RendezvousEnv, kwargs={"num_agents": 3},
                 about="3 point masses in 2D meet at a common point"))
register(EnvSpec("MPE-simple-spread-v3", _simple_spread,
                 about="JaxMARL's MPE simple_spread (continuous actions) through from_jaxmarl"))
register(EnvSpec("MPE-simple-spread-discrete-v3", _simple_spread,
                 kwargs={"action_type": "Discrete"},
                 about="the same with its 5 discrete moves, as JaxMARL's own baselines train "
                       "it (a categorical actor)"))
