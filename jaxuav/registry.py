"""Named scenarios: `jaxuav.make("UAV-v0", **shape_kwargs) -> (env, params)`.

In the spirit of `gymnax.make`, `jumanji.make` and `jaxmarl.make`: a name gives an env (shape
integers) and its params (physics, reward); keyword arguments override the shapes. A config
names its scenario with `env.scenario`; its other `env.*` keys override the scenario's values.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

from jaxuav.env.rendezvous import RendezvousEnv
from jaxuav.env.types import EnvParams
from jaxuav.env.uav_env import UAVEnv


@dataclass(frozen=True)
class Scenario:
    """An env class, its shape integers and the EnvParams values that differ from defaults."""

    make_env: Callable[..., Any]
    shapes: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)
    about: str = ""


SCENARIOS: dict[str, Scenario] = {
    "UAV-v0": Scenario(UAVEnv, about="the default: 4 UAVs, 8 obstacles, calm air"),
    "UAV-dense-v0": Scenario(UAVEnv, {"num_obstacles": 16},
                             about="16 obstacles in the same band: narrower gaps"),
    "UAV-windy-v0": Scenario(UAVEnv, params={"wind_std": 1.0, "wind_mean": (0.3, 0.0, 0.0)},
                             about="gusts of 1 m/s^2 per step and a steady cross-wind"),
    "UAV-8-v0": Scenario(UAVEnv, {"num_uavs": 8}, about="8 UAVs"),
    "UAV-reduced-sensing-v0": Scenario(UAVEnv, {"num_rays": 0}, {"sensing_radius": 20.0},
                                       about="no range rays and a 20 m sensing radius"),
    "Rendezvous-v0": Scenario(RendezvousEnv, {"num_agents": 3},
                              about="3 point masses in 2D meet at a common point"),
}


def scenario(name: str) -> Scenario:
    if name not in SCENARIOS:
        raise KeyError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    return SCENARIOS[name]


def make(name: str = "UAV-v0", **shape_kwargs) -> tuple[Any, Any]:
    """(env, params) of a named scenario; keyword arguments override its shape integers."""
    s = scenario(name)
    env = s.make_env(**{**s.shapes, **shape_kwargs})
    params = env.default_params
    if s.params:
        params = params.replace(**_as_param_values(params, s.params))
    return env, params


def _as_param_values(params: Any, values: dict) -> dict:
    """Lists and tuples become arrays where the params hold arrays (e.g. wind_mean)."""
    import jax.numpy as jnp

    out = {}
    for k, v in values.items():
        default = getattr(params, k)
        out[k] = jnp.asarray(v, jnp.float32) if hasattr(default, "shape") else v
    return out


def uav_scenario_names() -> list[str]:
    """The scenarios a config can name (`env.scenario`): those of `UAVEnv`."""
    return [k for k, s in SCENARIOS.items() if s.make_env is UAVEnv]


def config_defaults(name: str) -> dict:
    """{"env.<key>": value} that UAV scenario `name` sets, as a config's defaults."""
    s = scenario(name)
    assert s.make_env is UAVEnv and set(s.params) <= set(EnvParams.__dataclass_fields__)
    values = {**s.shapes, **{k: list(v) if isinstance(v, tuple) else v
                             for k, v in s.params.items()}}
    return {f"env.{k}": v for k, v in values.items()}


def make_env(config) -> UAVEnv:
    """The UAV env of a `Config` (its params are `config.env_params()`)."""
    e = config.env
    return UAVEnv(num_uavs=e.num_uavs, num_obstacles=e.num_obstacles, grid_size=e.grid_size,
                  num_neighbours=e.num_neighbours,
                  num_obstacles_observed=e.num_obstacles_observed, patch_half=e.patch_half,
                  num_rays=e.num_rays)
