"""Roll a policy out over many episodes (jitted, vmapped) and collect per-episode metrics.

`rollout_stats` works for any env of the contract in `jaxuav.env.protocol`; `rollout_episode`,
which records trajectories for pictures, also reads `state.pos`, `state.arrived`,
`state.crashed` and info["coverage"], as `UAVEnv` has them.
A policy is `policy_fn(key, obs) -> action` for one env: obs (N, obs_size), action
(N, action_size) in [-1, 1]. A recurrent policy passes `init_carry` (its state for one env, e.g. (N, hidden)) and has
the form `policy_fn(key, obs, carry, done) -> (action, carry)`, where done (N,) bool is the
previous step's done (all True on an episode's first observation): reset the carry there.

A planner that needs the env's state rather than its observation (e.g. the PSO baseline) passes
`with_state=True`: the policy then also receives the state of the env given to rollout_stats /
rollout_episode (not of the AutoResetWrapper that rollout_stats adds), as a last argument:
`policy_fn(key, obs, state)` or `policy_fn(key, obs, carry, done, state)`. Everything else, keys
included, is unchanged, so every policy flies the same scenarios (reset keys, gusts) for the same
evaluation key; with the flag off the compiled programs are the ones without it.

policy_fn is a static argument of the compiled rollout: pass the same function object to reuse
it. To evaluate new network weights without recompiling, pass
`jax.tree_util.Partial(apply_fn, weights)`; its arrays are traced, only apply_fn is static.

Where every part of a rollout has an identity that another process would find alike (the env's
repr, and each function's: `jaxuav.program_store.function_identity`, which the policies,
planners and random actions of jaxuav have), the compiled rollout goes through the program
store: a later process reads it back instead of tracing it. Any other rollout is compiled in
this process as before.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from functools import partial
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial

from jaxuav.env import AutoResetWrapper
from jaxuav.program_store import compile_program, tree_identity


def _stateless(policy: Callable, key: jax.Array, obs: jax.Array, carry: Any, done: jax.Array,
               *state: Any):
    return policy(key, obs, *state), carry


def _as_recurrent(policy_fn: Callable, init_carry: Any) -> tuple[Partial, Any]:
    """The policy in the recurrent form, as a pytree, with its initial carry."""
    policy = policy_fn if isinstance(policy_fn, Partial) else Partial(policy_fn)
    if init_carry is not None:
        return policy, init_carry
    return Partial(_stateless, policy), ()


_STORED: OrderedDict[str, Callable] = OrderedDict()  # this process's, by identity and types
MAX_STORED = 64
_stored_compiles = 0


def programs_compiled() -> int:
    """Rollout programs compiled in this process so far (through the store or not)."""
    return _stored_compiles + _rollout_stats._cache_size() + _episode._cache_size()


def _env_chain(env) -> list[type]:
    """The classes of env and of every env it wraps (whose modules a rollout traces)."""
    types = [type(env)]
    while hasattr(env, "env"):
        env = env.env
        types.append(type(env))
    return types


def _through_store(name: str, body: Callable, env, static: dict, args: tuple):
    """body(env, *args, **static) compiled through the program store, or None where the
    rollout has no identity another process would find alike (see the module docstring)."""
    global _stored_compiles
    tree = tree_identity(args)
    if tree is None or " at 0x" in repr(env):
        return None
    identity = json.dumps([name, repr(env), sorted(static.items()), tree])
    types = repr([jax.typeof(x) for x in jax.tree.leaves(args)])
    program = _STORED.get(identity + types)
    if program is None:
        _stored_compiles += 1
        program = compile_program(lambda *a: body(env, *a, **static), args, identity,
                                  owners=_env_chain(env))
        _STORED[identity + types] = program
        while len(_STORED) > MAX_STORED:
            _STORED.popitem(last=False)
    _STORED.move_to_end(identity + types)
    return program(*args)


def _rollout_stats_of(env, policy: Partial, key: jax.Array, params: Any, init_carry: Any,
                      num_episodes: int, with_state: bool = False) -> dict[str, jax.Array]:
    wrapped = AutoResetWrapper(env)
    k_reset, key = jax.random.split(key)
    obs, state = jax.vmap(wrapped.reset, (0, None))(jax.random.split(k_reset, num_episodes),
                                                     params)
    carry = jax.tree.map(lambda x: jnp.broadcast_to(x, (num_episodes, *jnp.shape(x))), init_carry)
    done = jnp.ones((num_episodes, env.num_agents), bool)
    # Placeholder per-episode stats with the right shapes, filled when each episode first ends.
    _, _, _, _, info0 = jax.eval_shape(lambda: wrapped.step_envs(
        jax.random.split(key, num_episodes), state,
        jnp.zeros((num_episodes, env.num_agents, env.action_size)), params))
    stats = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), info0["episode"])
    recorded = jnp.zeros(num_episodes, bool)

    def body(loop):
        key, obs, state, carry, done, stats, recorded = loop
        key, k_act, k_step = jax.random.split(key, 3)
        k_acts = jax.random.split(k_act, num_episodes)
        if with_state:
            action, carry = jax.vmap(policy)(k_acts, obs, carry, done, state.env_state)
        else:
            action, carry = jax.vmap(policy)(k_acts, obs, carry, done)
        # Each env's first episode is all that is read: no new one is started.
        obs, state, _, done, info = wrapped.step_envs(
            jax.random.split(k_step, num_episodes), state, action, params, reset=False)
        first = info["episode_done"] & ~recorded
        stats = jax.tree.map(
            lambda new, old: jnp.where(first.reshape(-1, *[1] * (old.ndim - 1)), new, old),
            info["episode"], stats)
        return key, obs, state, carry, done, stats, recorded | info["episode_done"]

    loop = (key, obs, state, carry, done, stats, recorded)
    return jax.lax.while_loop(lambda loop: ~jnp.all(loop[-1]), body, loop)[-2]


_rollout_stats = partial(jax.jit, static_argnames=("env", "num_episodes", "with_state"))(
    _rollout_stats_of)


def rollout_stats(env, policy_fn: Callable, key: jax.Array, num_episodes: int,
                  params: Any, init_carry: Any = None, *, with_state: bool = False
                  ) -> dict[str, np.ndarray]:
    """Run num_episodes independent episodes of `env` to their end under policy_fn.

    Episodes run in parallel (vmap) inside one compiled while-loop, which stops once every
    episode has ended (terminated, or truncated at params.max_steps).
    Returns per-episode numpy arrays (E = num_episodes):
      "return" (E,) team return; "components" (E, R) summed reward components (unweighted,
      in the order of env.reward_components); "arrivals", "crashes" (E,) fraction of agents
      that arrived / crashed; "success" (E,) bool, all arrived; "length" (E,) int steps; and
      each of env.episode_metrics by name, (E, *shape) (for UAVEnv: crashes by cause,
      coverage, min_separation, fence_contacts, path_length, arrival_step).
    with_state: also pass the env's state to policy_fn (see the module docstring).
    """
    policy, carry = _as_recurrent(policy_fn, init_carry)
    static = {"num_episodes": num_episodes, "with_state": with_state}
    stats = _through_store("rollout_stats", _rollout_stats_of, env, static,
                           (policy, key, params, carry))
    if stats is None:
        stats = _rollout_stats(env, policy, key, params, carry, **static)
    return {name: np.asarray(value) for name, value in jax.device_get(stats).items()}


def rollout_episode(env, policy_fn: Callable, key: jax.Array, params: Any,
                    num_steps: int | None = None, init_carry: Any = None, *,
                    with_state: bool = False) -> tuple[dict[str, np.ndarray], Any]:
    """One episode of the raw env, for pictures and waypoints; policy_fn as in rollout_stats.

    Runs num_steps steps (default params.max_steps), stopping the record where the episode ends.
    Returns (traj, final_state): traj["pos"] (T + 1, N, 3) m, start included; traj["arrived"],
    traj["crashed"] (T + 1, N) bool; traj["reward"] (T,) team reward; traj["components"] (T, 3)
    r_time, r_safety, r_coverage (unweighted); traj["coverage"] (T,); in a world with intruders
    traj["obstacles"] (T + 1, M + I, 4), the cylinders at every step; T = episode length.
    final_state is the EnvState at the end of the episode (numpy leaves).
    with_state: also pass the env's state to policy_fn (see the module docstring).
    """
    policy, carry = _as_recurrent(policy_fn, init_carry)
    num_steps = int(params.max_steps) if num_steps is None else num_steps
    static = {"num_steps": num_steps, "with_state": with_state}
    out = _through_store("rollout_episode", _episode_of, env, static, (policy, key, params, carry))
    record, final = out if out is not None else _episode(env, policy, key, params, carry,
                                                         **static)
    record, final = jax.device_get((record, final))
    length = int(record["length"])
    traj = {
        "pos": record["pos"][:length + 1],
        "arrived": record["arrived"][:length + 1],
        "crashed": record["crashed"][:length + 1],
        "reward": record["reward"][:length],
        "components": record["components"][:length],
        "coverage": record["coverage"][:length],
    }
    if "obstacles" in record:
        traj["obstacles"] = record["obstacles"][:length + 1]
    return traj, final


def _episode_of(env, policy: Partial, key: jax.Array, params: Any, init_carry: Any,
                num_steps: int, with_state: bool = False):
    k_reset, key = jax.random.split(key)
    obs, state = env.reset(k_reset, params)
    done = jnp.ones(env.num_agents, bool)
    moving = getattr(state, "intruder_vel", None) is not None  # a world with intruders

    def step(loop, k):
        obs, state, carry, done, over = loop
        k_act, k_step = jax.random.split(k)
        if with_state:
            action, carry = policy(k_act, obs, carry, done, state)
        else:
            action, carry = policy(k_act, obs, carry, done)
        obs, new_state, reward, done, info = env.step(k_step, state, action, params)
        # After the end, hold the final state (the raw env would keep counting time).
        new_state = jax.tree.map(lambda a, b: jnp.where(over, a, b), state, new_state)
        out = {"pos": new_state.pos, "arrived": new_state.arrived, "crashed": new_state.crashed,
               "reward": jnp.where(over, 0.0, reward[0]),
               "components": jnp.where(over, 0.0, info["reward_components"][0]),
               "coverage": info["coverage"],
               "live": ~over}
        if moving:
            out["obstacles"] = new_state.obstacles
        over = over | info["terminated"] | info["truncated"]
        return (obs, new_state, carry, done, over), out

    loop = (obs, state, init_carry, done, jnp.zeros((), bool))
    (_, final, _, _, _), out = jax.lax.scan(step, loop, jax.random.split(key, num_steps))
    record = {
        "pos": jnp.concatenate([state.pos[None], out["pos"]]),
        "arrived": jnp.concatenate([state.arrived[None], out["arrived"]]),
        "crashed": jnp.concatenate([state.crashed[None], out["crashed"]]),
        "reward": out["reward"],
        "components": out["components"],
        "coverage": out["coverage"],
        "length": jnp.sum(out["live"]),
    }
    if moving:
        record["obstacles"] = jnp.concatenate([state.obstacles[None], out["obstacles"]])
    return record, final


_episode = partial(jax.jit, static_argnames=("env", "num_steps", "with_state"))(_episode_of)
