"""Compiled programs of a training run, and the cache that shares them between runs.

A `Chunk` is num_updates updates of every seed in one compiled call. `CompileCache` keeps
compiled programs for the runs that own it (a session, or a grid of runs) and hands one back
for any run whose traced inputs are equal. It is bounded (least recently used first out).
Its key is everything the programs trace: the config without its seed and without what only
the host reads (`program_key`), the env, and the types of the env's params. The seed cannot
leak into a program: the algorithm a program is traced from is built from the config with seed 0
(`traced_config`); seeds enter only as raw key data. The env's params are inputs of the
programs, not constants in them (`with_env_params`), so runs that differ only in their values
(reward weights, wind, episode length, a scenario id of the same env) share their programs.
"""

from __future__ import annotations

import copy
import json
from collections import OrderedDict
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import checkify

from jaxuav.algorithms import seed_keys
from jaxuav.config import Config
from jaxuav.devices import Layout
from jaxuav.program_store import compile_program


class NonFiniteError(RuntimeError):
    """A debug check found a NaN or inf inside the compiled step."""


def traced_config(config: Config) -> Config:
    """What a compiled program may read of `config`: all of it but the seed."""
    return config.replace(seed=0)


# Keys only the host reads: the run's files and its pace (the updates of a chunk are part of
# each chunk's own key).
HOST_ONLY = ("updates_per_chunk", "checkpoint_every", "keep_checkpoints", "tensorboard")


def program_key(config: Config) -> dict:
    """The part of `config` that the programs of a run are traced from: `traced_config` without
    HOST_ONLY, and without total_timesteps where no learning-rate schedule reads it (so a
    grid's runs that differ only in their length, such as a check at twice the steps, share
    their programs). The env's id and params values are left out too: the programs take the
    params as inputs, and the env itself is keyed as built (`CompileCache.get`)."""
    key = traced_config(config).to_dict()
    for name in HOST_ONLY if config.anneal_lr else (*HOST_ONLY, "total_timesteps"):
        del key[name]
    del key["env"]["id"], key["env"]["params"]
    return key


def params_types(env_params: Any) -> str:
    """The tree and the type of every leaf of an env's params: what a program that takes them
    as inputs is compiled for (a weak-typed Python float and a float32 array are not alike)."""
    return repr((jax.tree.structure(env_params), [jax.typeof(x) for x in
                                                  jax.tree.leaves(env_params)]))


def with_env_params(algorithm, env_params: Any):
    """A copy of `algorithm` that reads `env_params` (inside a program: its traced inputs) as
    its env's params. Algorithms read `self.env_params` when they are traced, never when they
    are built, so the params a compiled program runs on are the ones it is called with."""
    twin = copy.copy(algorithm)
    twin.env_params = env_params
    return twin


def seed_mode(config: Config) -> str:
    if config.seed_mode != "auto":
        return config.seed_mode
    # On CPU, one program over all seeds (vmap, or lax.map inside the program) was measured
    # slower in total than the seeds one after another (see benchmarks/RESULTS.md); GPUs gain
    # from vmap.
    return "vmap" if jax.default_backend() == "gpu" else "sequential"


def program_identity(algorithm, what: list) -> str:
    """Everything a program of `algorithm` traces that its inputs' types do not show:
    program_key of its config, its env (as its repr shows it: every static size), the types
    of the env's params, and `what`. The same in every process, unlike a hash."""
    return json.dumps([program_key(algorithm.config), repr(algorithm.raw_env),
                       params_types(algorithm.env_params), *what], sort_keys=True)


def compile_traced(algorithm, fn: Callable, args: tuple, what: list,
                   donate_argnums: tuple[int, ...] = ()) -> Callable:
    """fn of `algorithm` compiled for `args`, through the program store: a process that
    traced it before left it there (`jaxuav.program_store`)."""
    identity = program_identity(algorithm, what)
    # An env without a repr of its own (object.__repr__, an address) has no identity that
    # another process could find: its programs are compiled for this process only.
    return compile_program(fn, args, identity if " at 0x" not in identity else None,
                           owners=(type(algorithm), type(algorithm.raw_env)),
                           donate_argnums=donate_argnums)


class CompileCache:
    """Compiled programs keyed on everything they trace; at most `size` are kept."""

    def __init__(self, size: int = 16):
        self.size = size
        self._programs: OrderedDict[str, Any] = OrderedDict()

    def __len__(self) -> int:
        return len(self._programs)

    def get(self, algorithm, what: list, make: Callable[[], Any]) -> Any:
        """make(), or the program made before for an algorithm of equal program_key(config),
        env and params types, and equal `what`."""
        key = json.dumps([program_identity(algorithm, what), hash(algorithm.raw_env)])
        if key in self._programs:
            self._programs.move_to_end(key)
        else:
            self._programs[key] = make()
            while len(self._programs) > self.size:
                self._programs.popitem(last=False)
        return self._programs[key]


class Chunk:
    """num_updates updates of every seed: (state batched over seeds, the env's params) ->
    (state, metrics with leading axes (seeds, num_updates)). vmap and map compile one program
    over all seeds; sequential compiles the single-seed program once and runs it for each seed
    in turn. Any run whose algorithm `CompileCache` keys alike may call it with its own params."""

    def __init__(self, algorithm, mode: str, num_updates: int, state: Any):
        def one(s, env_params):
            return with_env_params(algorithm, env_params).run(s, num_updates)

        # On several devices (config.devices), inputs and outputs keep the state's layout.
        self.layout = Layout.of(algorithm.config)
        self.debug = algorithm.config.debug_checks
        if self.debug:  # every float op is checked; the first NaN/inf names its source line
            one = checkify.checkify(one, errors=checkify.float_checks)
        self.mode = mode
        params = algorithm.env_params
        what = ["chunk", mode, num_updates]
        if mode == "sequential":
            self._fn = self._compile(algorithm, one, self._single(state, 0), params, what,
                                     env_axis=0)
        else:
            batched = (jax.vmap(one, in_axes=(0, None)) if mode == "vmap" else
                       (lambda s, p: jax.lax.map(lambda x: one(x, p), s)))
            self._fn = self._compile(algorithm, batched, state, params, what, env_axis=1)

    def _compile(self, algorithm, fn, state: Any, env_params: Any, what: list, env_axis: int):
        if self.layout is None and not self.debug:
            return compile_traced(algorithm, fn, (state, env_params), what, donate_argnums=(0,))
        if self.layout is None:
            return jax.jit(fn, donate_argnums=0).lower(state, env_params).compile()
        layout = self.layout.shardings(state, env_axis)
        return jax.jit(fn, donate_argnums=0, in_shardings=(layout, self.layout.replicated),
                       out_shardings=(layout, self.layout.replicated)
                       ).lower(state, env_params).compile()

    def _single(self, state: Any, i: int) -> Any:
        """Seed i of a state batched over seeds, on its layout."""
        single = _take_seed(state, i)
        return single if self.layout is None else self.layout.place(single, env_axis=0)

    def __call__(self, state: Any, env_params: Any):
        if self.mode != "sequential":
            return self._checked(self._fn(state, env_params))
        seeds = jax.tree.leaves(state)[0].shape[0]
        outs = [self._checked(self._fn(self._single(state, i), env_params))
                for i in range(seeds)]
        return _stack_seeds(*outs)

    def _checked(self, out):
        if not self.debug:
            return out
        err, out = out
        message = err.get()
        if message:
            raise NonFiniteError(message.splitlines()[0])
        return out


# One program each (leaf by leaf, eagerly, they were hundreds of dispatches per chunk).
_take_seed = jax.jit(lambda tree, i: jax.tree.map(lambda x: x[i], tree))
_stack_seeds = jax.jit(lambda *trees: jax.tree.map(lambda *xs: jnp.stack(xs), *trees))


def initial_state(cache: CompileCache, algorithm, config: Config) -> Any:
    """The fresh training state of every seed of `config`, (seeds, ...), on its layout;
    `algorithm` is built from `traced_config(config)`."""
    # Raw key data on the host: the same input on every process of a multi-process run.
    raw = np.asarray(jax.random.key_data(seed_keys(config)))
    layout = Layout.of(config)

    def init(raw_keys, env_params):
        keys = jax.random.wrap_key_data(raw_keys)
        return jax.vmap(with_env_params(algorithm, env_params).init)(keys)

    params = algorithm.env_params

    def compile_init():
        if layout is None:
            return compile_traced(algorithm, init, (raw, params), ["init"])
        shardings = layout.shardings(jax.eval_shape(init, raw, params), env_axis=1)
        return jax.jit(init, in_shardings=layout.replicated,
                       out_shardings=shardings).lower(raw, params).compile()

    return cache.get(algorithm, ["init", config.num_seeds], compile_init)(raw, params)
