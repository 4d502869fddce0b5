"""The cache of compiled programs (`jaxuav.host.compiled.CompileCache`) shares a program only
between configs whose programs are the same: configs that differ in what only the host reads
(checkpoints, chunk size, TensorBoard) or, without a learning-rate schedule, in their length
trace the very same programs; a schedule makes the length part of the program."""

import jax

from jaxuav.config import load
from jaxuav.host.compiled import CompileCache, traced_config
from jaxuav.mappo.trainer import Trainer

SMOKE = ["total_timesteps=512", "updates_per_chunk=2", "checkpoint_every=2",
         "keep_checkpoints=3"]
HOST_AND_LENGTH = ["total_timesteps=2048", "updates_per_chunk=4", "checkpoint_every=4",
                   "keep_checkpoints=1", "tensorboard=true"]


def programs(overrides: list[str]) -> tuple[str, str]:
    """The optimisable text of a config's init and two-update chunk programs."""
    trainer = Trainer(traced_config(load("smoke", overrides)))
    key = jax.random.key(0)
    init = jax.jit(trainer.init).lower(key)
    state = jax.eval_shape(trainer.init, key)
    chunk = jax.jit(lambda s: trainer.run(s, 2)).lower(state)
    return init.as_text(), chunk.as_text()


def shares(first: list[str], second: list[str]) -> bool:
    """Whether a cache hands the program made for `first` back for `second`."""
    cache, made = CompileCache(), []

    def make():  # stands in for compiling: counts the programs made
        made.append(None)
        return len(made)

    for overrides in (first, second):
        config = load("smoke", overrides)
        cache.get(config, Trainer(config).raw_env, ["chunk", 2], make)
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
