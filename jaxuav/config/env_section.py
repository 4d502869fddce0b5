"""The config's env section: an id from the registry, then `env.<name>` keys that the env
itself defines and checks.

`env.<name>` is one of the env's constructor keyword arguments (`EnvSpec.constructor_defaults`)
or one of its params fields; anything else is an unknown key, with the nearest of the env's
own keys suggested. Values are typed by their defaults. The env then judges them, in one place
each: its constructor raises ValueError (one problem per line, "name: ...") and its
`check_params` lists the params' problems. Only values that differ from the id's are kept, so a
config says exactly what it changes.
"""

from __future__ import annotations

import dataclasses
import difflib
from typing import Any

from jaxuav import registry
from jaxuav.config.coerce import coerce, param_hint, param_size
from jaxuav.config.schema import EnvConfig


def param_defaults(params: Any) -> dict[str, Any]:
    """{field: value} of a params pytree (a dataclass; anything else has no fields)."""
    if not dataclasses.is_dataclass(params):
        return {}
    return {f.name: getattr(params, f.name) for f in dataclasses.fields(params)}


def jsonable(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    return list(value) if isinstance(value, tuple) else value


def _id_defaults(env_id: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """({constructor keyword: default}, {params field: default}) of a registered id."""
    _, params = registry.make_from(EnvConfig(id=env_id))
    return registry.spec(env_id).constructor_defaults(), param_defaults(params)


def env_keys(env_id: str) -> list[str]:
    """Every `env.*` key the env of `env_id` accepts (for suggestions and --help-config)."""
    ctor, fields = _id_defaults(env_id)
    return ["env.id", *(f"env.{k}" for k in ctor), *(f"env.{k}" for k in fields)]


def resolve(values: dict[str, Any], problems: list[str]) -> EnvConfig:
    """EnvConfig from flat {"env.id": ..., "env.<name>": ..., "env.params": {...}}; problems
    (each naming its key) are appended to `problems`."""
    env_id = values.pop("env.id", values.pop("env.scenario", EnvConfig.id))
    if not isinstance(env_id, str) or env_id not in registry.ids():
        problems.append(f"env.id: {env_id!r} is not a registered env; choose one of "
                        f"{', '.join(registry.ids())}")
        return EnvConfig()
    try:
        ctor, fields = _id_defaults(env_id)
    except ImportError as err:
        problems.append(f"env.id: {env_id}: {err}")
        return EnvConfig(id=env_id)
    saved = values.pop("env.params", {})
    if not isinstance(saved, dict):
        problems.append(f"env.params: expected a table of params, got {saved!r}")
        saved = {}
    raw = {**{f"env.{k}": v for k, v in saved.items()}, **values}
    kwargs, params = {}, {}
    for key, value in raw.items():
        name = key[len("env."):]
        if name in ctor:
            value, problem = coerce(key, value, param_hint(ctor[name]))
            if problem:
                problems.append(problem)
            elif value != ctor[name]:
                kwargs[name] = value
        elif name in fields:
            value, problem = _coerce_param(key, value, fields[name])
            if problem:
                problems.append(problem)
            elif value != jsonable(fields[name]):
                params[name] = value
        else:
            problems.append(unknown_env_key(key, env_id))
    env = EnvConfig(id=env_id, kwargs=kwargs, params=params)
    problems += env_problems(env)
    return env


def _coerce_param(key: str, value: Any, default: Any) -> tuple[Any, str | None]:
    size = param_size(default)
    value, problem = coerce(key, value, param_hint(default))
    if problem is None and size is not None and len(value) != size:
        problem = f"{key}: expected a list of {size} numbers, got {list(value)!r}"
    if problem and size is not None and "expected" in problem:
        problem = f"{key}: expected a list of {size} numbers, got {value!r}"
    return jsonable(value), problem


def env_problems(env: EnvConfig) -> list[str]:
    """What the env says about these keyword arguments and params (empty if nothing)."""
    try:
        made, params = registry.make_from(env)
    except ValueError as err:  # the constructor's problems, one per line
        return [f"env.{line}" for line in str(err).splitlines()]
    return [f"env.{p}" for p in made.check_params(params)]


def unknown_env_key(key: str, env_id: str) -> str:
    close = difflib.get_close_matches(key, env_keys(env_id), n=1, cutoff=0.6)
    hint = f"; did you mean '{close[0]}'?" if close else \
        "; run with --help-config to list its keys"
    return f"{key}: unknown key for env {env_id}{hint}"
