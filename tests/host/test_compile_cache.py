"""The cache of compiled programs (`jaxuav.host.compiled.CompileCache`) shares a program only
between configs whose programs are the same: configs that differ in what only the host reads
(checkpoints, chunk size, TensorBoard) or, without a learning-rate schedule, in their length
trace the very same programs; a schedule makes the length part of the program. The env's params
are inputs of the programs: configs that differ only in their values share them, and a shared
program runs on the params it is given."""

import jax
import numpy as np

from jaxuav.config import load
from jaxuav.host.compiled import Chunk, CompileCache, initial_state, traced_config, with_env_params
from jaxuav.mappo.trainer import Trainer, make_train

SMOKE = ["total_timesteps=512", "updates_per_chunk=2", "checkpoint_every=2",
         "keep_checkpoints=3"]
HOST_AND_LENGTH = ["total_timesteps=2048", "updates_per_chunk=4", "checkpoint_every=4",
                   "keep_checkpoints=1", "tensorboard=true"]


def programs(overrides: list[str]) -> tuple[str, str]:
    """The optimisable text of a config's init and two-update chunk programs, which take the
    env's params as inputs, as the host compiles them."""
    trainer = Trainer(traced_config(load("smoke", overrides)))
    key, params = jax.random.key(0), trainer.env_params
    init = jax.jit(lambda k, p: with_env_params(trainer, p).init(k)).lower(key, params)
    state = jax.eval_shape(trainer.init, key)
    chunk = jax.jit(lambda s, p: with_env_params(trainer, p).run(s, 2)).lower(state, params)
    return init.as_text(), chunk.as_text()


def shares(first: list[str], second: list[str]) -> bool:
    """Whether a cache hands the program made for `first` back for `second`."""
    cache, made = CompileCache(), []

    def make():  # stands in for compiling: counts the programs made
        made.append(None)
        return len(made)

    for overrides in (first, second):
        config = load("smoke", overrides)
        cache.get(Trainer(config), ["chunk", 2], make)
    return len(made) == 1


def test_host_keys_and_an_unscheduled_length_share_programs_that_are_the_same():
    fixed = ["anneal_lr=false"]
    assert shares([*SMOKE, *fixed], [*SMOKE, *fixed, *HOST_AND_LENGTH])
    assert programs([*SMOKE, *fixed]) == programs([*SMOKE, *fixed, *HOST_AND_LENGTH])


def test_a_learning_rate_schedule_makes_the_length_part_of_the_program():
    longer = ["total_timesteps=2048"]
    assert shares(SMOKE, [*SMOKE, *HOST_AND_LENGTH[1:]])  # the host's keys alone
    assert not shares(SMOKE, [*SMOKE, *longer])
    assert programs(SMOKE)[1] != programs([*SMOKE, *longer])[1]
    assert shares(SMOKE, [*SMOKE, "seed=3"])  # no program reads the seed
    assert not shares(SMOKE, [*SMOKE, "lr=0.002"])


VALUES = ["env.reward_weights=[0.2,0.3,0.5]", "env.max_steps=15", "env.wind_std=0.5"]


def test_configs_that_differ_in_env_param_values_share_programs():
    assert shares(SMOKE, [*SMOKE, *VALUES])
    assert shares(SMOKE, [*SMOKE, "env.id=UAV-windy-v0"])  # a scenario of the same env
    assert not shares(SMOKE, [*SMOKE, "env.num_uavs=3"])  # another env: other shapes
    assert programs(SMOKE) == programs([*SMOKE, *VALUES])


def test_a_shared_program_runs_on_the_params_it_is_given():
    """The chunk compiled for the smoke config, called with other params, trains as a program
    compiled for those params (make_train, which holds them as constants) does."""
    first = Trainer(load("smoke", SMOKE))
    config = load("smoke", [*SMOKE, *VALUES])
    other = Trainer(config)
    cache = CompileCache()
    initial_state(cache, first, load("smoke", SMOKE))  # compiles the init program
    state = initial_state(cache, other, config)
    assert len(cache) == 1  # the init program compiled for `first`, run on `other`'s params
    chunk = Chunk(first, "sequential", 2, state)
    _, metrics = chunk(state, other.env_params)
    _, expected = jax.jit(make_train(config))(jax.random.key(config.seed))
    assert float(np.max(metrics["episode_length"])) <= 15  # the episodes end at max_steps
    for name in ("return", "episode_length", "r_time", "r_safety", "r_coverage"):
        np.testing.assert_allclose(metrics[name][0], expected[name], rtol=1e-4, atol=1e-5,
                                   err_msg=name)
