"""The algorithm seam: what the host loop, checkpoints and `Policy` need of a learner.

A learner is chosen by the config's `algo` key. It is built from the config (and optionally an
env of the contract with its params) and offers:

    init(key) -> state                   the fresh training state of one seed (a pytree)
    run(state, num_updates) -> (state, metrics)
                                         num_updates updates in one pure, jittable call
                                         (metrics: scalars stacked to (num_updates,))
    actor_spec() -> ActorSpec            the actor it trains (hashable; saved with policies)
    actor_params(state) -> params        the actor's parameters in a state
    actor_template() -> shapes           the actor's parameter shapes of every seed
    actor_path                           where the actor lies in the state ("params.actor")
    loss_keys                            metrics that must stay finite
    describe() -> str                    one line for the start of a run
    raw_env, env_params                  the env it trains in (after its own wrappers) and
                                         its params. The host passes the params into its
                                         programs as inputs: read self.env_params when traced
                                         (init, run), never when built, so that runs differing
                                         only in param values share programs
                                         (`jaxuav.host.compiled.with_env_params`)

MAPPO (`jaxuav.mappo.Trainer`: CTDE with critic="centralised", independent with "local") is
the first. A new learner is a folder of its own and one entry in ALGORITHMS.
"""

from __future__ import annotations

from typing import Any, Protocol

from jaxuav.config import Config
from jaxuav.mappo.trainer import Trainer, seed_keys
from jaxuav.networks import ActorSpec


class Algorithm(Protocol):
    loss_keys: tuple[str, ...]
    actor_path: str
    config: Config
    raw_env: Any
    env_params: Any

    def init(self, key) -> Any: ...

    def run(self, state: Any, num_updates: int) -> tuple[Any, dict]: ...

    def actor_spec(self) -> ActorSpec: ...

    def actor_params(self, state: Any) -> Any: ...

    def actor_template(self) -> Any: ...

    def describe(self) -> str: ...


ALGORITHMS: dict[str, type] = {"mappo": Trainer}

__all__ = ["Algorithm", "ALGORITHMS", "make_algorithm", "seed_keys"]


def make_algorithm(config: Config, env=None, env_params=None) -> Algorithm:
    """The learner `config.algo` names, for the config's env (or `env` with `env_params`)."""
    return ALGORITHMS[config.algo](config, env, env_params)
