"""Configs from defaults, TOML files (shipped ones by name), saved JSON and `key=value`
overrides; each is checked in full (every problem, each naming its key) before it is
returned."""

from __future__ import annotations

import difflib
import functools
import json
import tomllib
import typing
from pathlib import Path
from typing import Any

from jaxuav.config import checks, env_section
from jaxuav.config.coerce import coerce
from jaxuav.config.schema import KEY_SECTION, SECTIONS, Config, ConfigError

SHIPPED = Path(__file__).parent.parent / "configs"  # the configs shipped with the package


def shipped_configs() -> list[str]:
    return sorted(p.stem for p in SHIPPED.glob("*.toml"))


@functools.cache  # get_type_hints evaluates every annotation anew: 10 ms a call
def _hints() -> dict[str, Any]:
    return {k: typing.get_type_hints(cls)[k] for cls in SECTIONS.values()
            for k in typing.get_type_hints(cls)}


def all_keys(env_id: str = "UAV-v0") -> list[str]:
    """Every key, with the env keys of `env_id`."""
    return [*KEY_SECTION, *env_section.env_keys(env_id)]


def _unknown(key: str, env_id: str) -> str:
    close = difflib.get_close_matches(key, all_keys(env_id), n=1, cutoff=0.6)
    hint = f"; did you mean '{close[0]}'?" if close else "; run with --help-config to list keys"
    return f"{key}: unknown key{hint}"


def build(values: dict[str, Any]) -> Config:
    """Config from flat {"lr": 1e-3, "env.num_uavs": 8, ...}; raises ConfigError."""
    problems: list[str] = []
    hints = _hints()
    env_values = {k: v for k, v in values.items() if k.startswith("env.")}
    flat = {}
    for key, value in values.items():
        if key.startswith("env."):
            continue
        # "ppo.lr" is "lr": a key may be written with its section.
        section, _, name = key.rpartition(".")
        if section and KEY_SECTION.get(name) == section:
            key = name
        if key not in KEY_SECTION:
            problems.append(_unknown(key, str(env_values.get("env.id", "UAV-v0"))))
            continue
        value, problem = coerce(key, value, hints[key])
        if problem:
            problems.append(problem)
        else:
            flat[key] = value
    env_problems: list[str] = []
    env = env_section.resolve(dict(env_values), env_problems)
    config = Config.of(env=env, **flat)
    problems += env_problems + checks.problems(config, env_ok=not env_problems)
    if problems:
        raise ConfigError(problems)
    return config


def parse_override(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise ConfigError([f"{text}: overrides are key=value (e.g. lr=3e-4 env.num_uavs=8)"])
    key, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare word, e.g. critic=local
    return key.strip(), value


def flatten(tree: dict, prefix: str = "") -> dict[str, Any]:
    """{"env": {"num_uavs": 8, "params": {...}}} -> {"env.num_uavs": 8, "env.params": {...}};
    TOML sections ([ppo] lr = ...) flatten the same way."""
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict) and not (prefix == "env." and k == "params"):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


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
        values.update(flatten(tree))
    for text in overrides:
        key, value = parse_override(text)
        values[key] = value
    return build(values)


def override(config: Config, overrides: list[str] | tuple) -> Config:
    """`config` with `key=value` overrides applied and checked like any other config."""
    values = flatten(config.to_dict())
    for text in overrides:
        key, value = parse_override(text)
        values[key] = value
    return build(values)


def from_dict(tree: dict) -> Config:
    """Config from the dict of `Config.to_dict()` (e.g. a run's saved config.json); configs
    saved before env ids (`env.scenario` and every shape key) read as the same config."""
    return build(flatten(tree))


def describe(env_id: str = "UAV-v0") -> str:
    """Every key with its default, for `--help-config`."""
    defaults = Config().to_dict()
    lines = [f"{k} = {json.dumps(defaults[k])}  [{KEY_SECTION[k]}]" for k in KEY_SECTION]
    spec_defaults = env_section.registry.spec(env_id).constructor_defaults()
    _, params = env_section.registry.make(env_id)
    lines.append(f"env.id = {json.dumps(env_id)}  (registered: "
                 f"{', '.join(env_section.registry.ids())})")
    lines += [f"env.{k} = {json.dumps(v)}  (constructor)" for k, v in spec_defaults.items()]
    lines += [f"env.{k} = {json.dumps(env_section.jsonable(v))}  (params)"
              for k, v in env_section.param_defaults(params).items()]
    return "\n".join(lines)
