"""jaxuav: multi-UAV path planning with multi-agent PPO, entirely in JAX.

    env, params = jaxuav.make("UAV-v0")                     # a named scenario
    train = jaxuav.make_train(jaxuav.load_config("smoke"))  # train(key), pure and jittable
    jaxuav.run(jaxuav.load_config("smoke"), "runs/smoke")   # the CLI's run, from Python
    policy = jaxuav.Policy.load("runs/smoke")               # a trained actor, ready to fly

The names below are loaded on first use, so `import jaxuav.env` (or any library module) does
not import the host layer (`jaxuav.host`, the commands).
"""

import importlib
import importlib.util
import os

# The crazyflow extra (jaxuav.envs.crazyflow) needs scipy's array API mode, which can only be
# chosen before scipy is first imported (jaxuav's dependencies import it): choose it here,
# only where the extra is installed (find_spec imports nothing).
if "scipy" not in __import__("sys").modules and importlib.util.find_spec("crazyflow"):
    os.environ.setdefault("SCIPY_ARRAY_API", "1")

from jaxuav.jax_release import warn_if_known_bad  # noqa: E402

__version__ = "0.1.0"

warn_if_known_bad()  # a JAX release known to compute wrong numbers: say so before anything runs

_EXPORTS = {  # name: (module, attribute)
    "make": ("jaxuav.registry", "make"),
    "make_env": ("jaxuav.registry", "make_env"),
    "register": ("jaxuav.registry", "register"),
    "EnvSpec": ("jaxuav.registry", "EnvSpec"),
    "make_train": ("jaxuav.mappo.trainer", "make_train"),
    "make_algorithm": ("jaxuav.algorithms", "make_algorithm"),
    "run": ("jaxuav.host.session", "run"),
    # Not "evaluate": importing the command module jaxuav.evaluate binds that name to it.
    "evaluate_run": ("jaxuav.evaluate", "evaluate"),
    "Policy": ("jaxuav.policy", "Policy"),
    "Config": ("jaxuav.config", "Config"),
    "ConfigError": ("jaxuav.config", "ConfigError"),
    "load_config": ("jaxuav.config", "load"),
    "MultiAgentEnv": ("jaxuav.env", "MultiAgentEnv"),
    "UAVEnv": ("jaxuav.envs.uav", "UAVEnv"),
    "RendezvousEnv": ("jaxuav.envs.rendezvous", "RendezvousEnv"),
    "WeightConditioned": ("jaxuav.env", "WeightConditioned"),
    "ActorSpec": ("jaxuav.networks", "ActorSpec"),
    "Shielded": ("jaxuav.envs.uav.safety", "Shielded"),
    "safety_filter": ("jaxuav.envs.uav.safety", "safety_filter"),
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'jaxuav' has no attribute {name!r}")
    module, attribute = _EXPORTS[name]
    return getattr(importlib.import_module(module), attribute)


def __dir__() -> list[str]:
    return sorted(__all__)
