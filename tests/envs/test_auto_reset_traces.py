"""The auto-reset wrapper traces an env's Python once per process for equal envs: programs that
differ elsewhere (other networks, other surrounding code) reuse the env's trace, and the
numbers are those of the env traced inline. An env that is not a hashable value is traced
inline in every program, and steps the same."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxuav.env import AutoResetWrapper
from jaxuav.envs.rendezvous import RendezvousEnv


class CountingEnv(RendezvousEnv):
    """RendezvousEnv that counts how often its step's Python runs (once per trace)."""

    traces = 0

    def step(self, key, state, action, params):
        type(self).traces += 1
        return super().step(key, state, action, params)


class UnhashableEnv(CountingEnv):
    """The same env, but not a value: it cannot be a static argument of a compiled call."""

    traces = 0
    __hash__ = None


def _program(env, scale: float):
    """A jitted rollout of 5 steps of 4 envs; `scale` makes each program a distinct one."""
    wrapped = AutoResetWrapper(env)
    params = env.default_params

    @jax.jit
    def run(key):
        _, state = jax.vmap(wrapped.reset, (0, None))(jax.random.split(key, 4), params)

        def body(state, k):
            action = scale * jnp.ones((4, env.num_agents, env.action_size))
            obs, state, rew, _, _ = wrapped.step_envs(jax.random.split(k, 4), state, action,
                                                      params)
            return state, (obs, rew)

        return jax.lax.scan(body, state, jax.random.split(key, 5))[1]

    return run(jax.random.key(3))


def test_equal_envs_are_traced_once_and_step_as_inline():
    CountingEnv.traces = UnhashableEnv.traces = 0
    shared = [_program(CountingEnv(3), s) for s in (0.5, -0.25)]
    again = _program(CountingEnv(3), 0.75)  # another env object, equal to the first
    assert CountingEnv.traces == 1
    inline = [_program(UnhashableEnv(3), s) for s in (0.5, -0.25)]
    assert UnhashableEnv.traces == 2  # traced inline, in each program
    for a, b in zip(shared, inline):
        for x, y in zip(a, b):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-6)
    assert not np.allclose(np.asarray(again[0]), np.asarray(shared[0][0]))
