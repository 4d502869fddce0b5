"""Collecting one rollout of `num_steps` over vmapped, auto-resetting envs."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from jaxuav.mappo.agent import Agent


@struct.dataclass
class EnvCarry:
    """What the rollout carries between steps (and between updates)."""

    env_state: Any  # batched AutoResetState, leading axis E
    obs: jax.Array  # (E, N, O) observation to act on
    critic_obs: jax.Array  # (E, K, C) critic input for the same step
    starts: jax.Array  # (E,) bool: obs is the first observation of an episode
    hidden_actor: tuple  # each (E N, H), before processing obs
    hidden_critic: tuple  # each (E K, H)


class Transition(NamedTuple):
    """One step of E envs; a rollout stacks them to (T, E, ...)."""

    obs: jax.Array  # (E, N, O)
    critic_obs: jax.Array  # (E, K, C)
    starts: jax.Array  # (E,) bool, resets the recurrent state before this step
    active: jax.Array  # (E, N) bool, UAV flying at obs (its action matters)
    action: jax.Array  # (E, N, A)
    log_prob: jax.Array  # (E, N)
    value: jax.Array  # (E, K), or (E, K, R) for the vector critic
    reward: jax.Array  # (E,) team reward
    terminated: jax.Array  # (E,) bool
    episode_end: jax.Array  # (E,) bool, terminated or truncated
    truncated: jax.Array  # (E,) bool
    final_value: jax.Array  # like value: V(final observation), used where truncated
    hidden_actor: tuple  # each (E, N, H): actor state before this step (before its reset)
    hidden_critic: tuple  # each (E, K, H): critic state before this step
    info: dict  # episode statistics, reward components (E, R) (and the episode's
    #             reward_weights (E, R) under weight conditioning)


def rollout(agent: Agent, env, params: dict, env_params, carry: EnvCarry, key: jax.Array,
            num_steps: int) -> tuple[EnvCarry, Transition, jax.Array]:
    """Run num_steps; returns the new carry, transitions (T, E, ...) and the value of the
    observation after the last step, (E, K) (or (E, K, R)), for bootstrapping."""
    num_envs = carry.obs.shape[0]

    def step(carry: EnvCarry, key):
        k_act, k_env = jax.random.split(key)
        starts = carry.starts[None]
        dist, hidden_actor = agent.policy(params, carry.hidden_actor, carry.obs[None], starts)
        value, hidden_critic = agent.value(params, carry.hidden_critic, carry.critic_obs[None],
                                           starts)
        action, log_prob = dist.sample_and_log_prob(seed=k_act)
        obs, env_state, reward, _, info = env.step_envs(
            jax.random.split(k_env, num_envs), carry.env_state, action[0], env_params)
        truncated = info["truncated"]
        critic_obs = agent.critic_input(obs, info["global_state"])

        # V(final observation) bootstraps a truncated episode. It continues the critic's
        # recurrent state, and is only computed on steps where some env truncated.
        def final_value(_):
            final = agent.critic_input(info["final_obs"], info["final_global_state"])
            v, _ = agent.value(params, hidden_critic, final[None], jnp.zeros_like(starts))
            return v[0]

        final_v = jax.lax.cond(jnp.any(truncated), final_value,
                               lambda _: jnp.zeros_like(value[0]), None)
        episode_end = info["episode_done"]
        active = jax.vmap(env.active)(carry.env_state)
        transition = Transition(
            obs=carry.obs, critic_obs=carry.critic_obs, starts=carry.starts, active=active,
            action=action[0], log_prob=log_prob[0], value=value[0], reward=reward[:, 0],
            terminated=info["terminated"], episode_end=episode_end, truncated=truncated,
            final_value=final_v,
            hidden_actor=_per_env(carry.hidden_actor, num_envs),
            hidden_critic=_per_env(carry.hidden_critic, num_envs),
            info={"episode_done": episode_end, "episode": info["episode"],
                  "reward_components": info["reward_components"][:, 0],
                  **({"reward_weights": info["reward_weights"]}
                     if "reward_weights" in info else {})})
        carry = EnvCarry(env_state=env_state, obs=obs, critic_obs=critic_obs,
                         starts=episode_end, hidden_actor=hidden_actor,
                         hidden_critic=hidden_critic)
        return carry, transition

    carry, transitions = jax.lax.scan(step, carry, jax.random.split(key, num_steps))
    last_value, _ = agent.value(params, carry.hidden_critic, carry.critic_obs[None],
                                carry.starts[None])
    return carry, transitions, last_value[0]


def _per_env(hidden: tuple, num_envs: int) -> tuple:
    """Hidden states (E S, H) of S sequences per env -> (E, S, H)."""
    return tuple(h.reshape(num_envs, -1, h.shape[-1]) for h in hidden)
