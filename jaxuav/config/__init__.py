"""Typed, frozen training configuration: sections (`schema`), typed coercion (`coerce`), the
env section that the env itself checks (`env_section`), range checks (`checks`), and files and
overrides (`files`). All problems are collected and reported together, each naming its key and
what is allowed, before anything is compiled."""

from jaxuav.config.files import (all_keys, build, describe, flatten, from_dict, load, override,
                                 parse_override, shipped_configs)
from jaxuav.config.schema import (KEY_SECTION, PLACEMENT_KEYS, SECTIONS, Config, ConfigError,
                                  EnvConfig, HostConfig, MORLConfig, NetworkConfig, PPOConfig,
                                  RunConfig, ShieldConfig)

__all__ = ["Config", "ConfigError", "EnvConfig", "RunConfig", "NetworkConfig", "PPOConfig",
           "MORLConfig", "ShieldConfig", "HostConfig", "SECTIONS", "KEY_SECTION",
           "PLACEMENT_KEYS", "load", "override", "from_dict", "build", "describe", "all_keys",
           "flatten", "parse_override", "shipped_configs"]
