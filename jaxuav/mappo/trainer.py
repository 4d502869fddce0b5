"""Training as pure functions: `Trainer` (init, one update, a chunk of updates) and
`make_train(config) -> train(key)`.

One update = a rollout of num_steps over num_envs envs, GAE, then update_epochs x
num_minibatches PPO steps on recurrent sequences of chunk_length steps; `train` scans over all
updates in one compiled program, and `jax.jit(jax.vmap(train))(keys)` trains several seeds at
once. The env is any env of the contract in `jaxuav.env.protocol`, wrapped in
`AutoResetWrapper` here.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxuav import registry
from jaxuav.config import Config, ConfigError
from jaxuav.env import AutoResetWrapper
from jaxuav.env.conditioning import WeightConditioned, WeightDistribution
from jaxuav.mappo.agent import Agent, action_head, actor_spec, make_agent
from jaxuav.mappo.rollout import EnvCarry, rollout
from jaxuav.mappo.update import make_batch, ppo_update
from jaxuav.networks import ActorSpec


@struct.dataclass
class RunnerState:
    """Everything training needs to continue exactly: a checkpoint saves all of it."""

    params: dict
    opt_state: Any
    env: EnvCarry
    key: jax.Array
    update: jax.Array  # () int32, updates done


def seed_keys(config: Config) -> jax.Array:
    """One key per seed; seed s is the same run whether trained alone or with others."""
    return jnp.stack([jax.random.key(config.seed + i) for i in range(config.num_seeds)])


def make_optimizer(config: Config) -> optax.GradientTransformation:
    """Adam after clipping by global norm, over params {"actor": ..., "critic": ...}: their
    gradients together (grad_clip "joint") or each network's alone ("separate"; Adam is
    per parameter, so this is an optimizer per network, as MAPPO's reference code has)."""
    steps = config.num_updates * config.update_epochs * config.num_minibatches
    lr = optax.linear_schedule(config.lr, 0.0, steps) if config.anneal_lr else config.lr
    clip = optax.clip_by_global_norm(config.max_grad_norm)
    if config.grad_clip == "separate":
        clip = optax.multi_transform({"actor": clip, "critic": clip},
                                     lambda params: {k: jax.tree.map(lambda _: k, v)
                                                     for k, v in params.items()})
    return optax.chain(clip, optax.adam(lr, eps=1e-5))


class Trainer:
    """MAPPO (CTDE, or independent with critic="local"): the pure pieces of training for one
    seed: init, one update, a chunk of updates; and the actor it trains (`actor_spec`,
    `actor_params`). It is the first implementation of the algorithm seam
    (`jaxuav.algorithms.Algorithm`)."""

    loss_keys = ("actor_loss", "value_loss", "entropy", "approx_kl", "grad_norm")
    actor_path = "params.actor"  # where the actor's parameters lie in the training state

    def __init__(self, config: Config, env=None, env_params=None):
        """env: any env of the contract in `jaxuav.env.protocol` (default: the config's
        registered env, `env.id`, with its params); env_params: its params (default:
        env.default_params). With an env of your own, the config's `env.*` keys are not used.
        With `shield="train"` the env is wrapped in its safety filter (`EnvSpec.shield`): the
        policy's sampled action (stored with its log-probability) is what the filter corrects,
        so the filter is part of the environment PPO learns in and the PPO ratio stays exact.
        With `weights="conditioned"` it is wrapped in `WeightConditioned`: every episode draws
        its own reward weights, which the agents observe."""
        self.config = config
        if env is None:
            env, env_params = registry.make_env(config), config.env_params()
        elif config.env.params:
            raise ConfigError([f"env.{k}: set in the config, but an env of your own was passed; "
                               f"pass its params as env_params instead"
                               for k in config.env.params])
        self.obs_size = env.obs_size  # what the env observes, before any ω
        if config.shield == "train":  # the filter is part of the env the policy learns in
            shield = registry.shield_of(config.env.id)
            if shield is None:
                raise ConfigError([f"shield: 'train' needs a safety filter, and none fits "
                                   f"{config.env.id}"])
            env = shield.wrap(env, shield.settings(config.safety.settings()))
        if config.weights == "conditioned":
            env = WeightConditioned(env, weight_distribution(config))
        self.raw_env = env  # what the agents see: the env before auto-reset
        self.env = AutoResetWrapper(env)
        self.env_params = env.default_params if env_params is None else env_params
        num_rewards = len(env.reward_components)
        self.critic_size = (env.global_state_size if config.network.critic == "centralised"
                            else env.obs_size)
        self.num_weights = num_rewards if config.weights == "conditioned" else 0
        self.head = action_head(env, self.env_params)
        self.agent: Agent = make_agent(config.network, env.num_agents, env.action_size,
                                       env.obs_size, self.critic_size,
                                       num_rewards if config.vector_critic else 0,
                                       self.num_weights, self.head, env.reward_components)
        self.optimizer = make_optimizer(config)

    def actor_spec(self) -> ActorSpec:
        """The actor this trainer trains (what a policy file or `Policy` rebuilds)."""
        return actor_spec(self.config.network, self.obs_size, self.raw_env.action_size,
                          self.num_weights, self.head, self.raw_env.reward_components)

    @staticmethod
    def actor_params(state: "RunnerState") -> dict:
        """The actor's parameters in a training state."""
        return state.params["actor"]

    def actor_template(self) -> Any:
        """Shapes of the actor's parameters of every seed, (seeds, ...), for restoring them
        alone from a checkpoint (tracing the whole init would trace the env)."""
        return jax.eval_shape(jax.vmap(self.init_params), seed_keys(self.config))["actor"]

    def describe(self) -> str:
        c = self.config
        memory = f"frames={c.network.frames}" if c.network.frames > 1 else f"rnn={c.rnn}/{c.cell}"
        return (f"MAPPO, critic={c.critic}, {memory}, "
                f"{'weights conditioned' if c.weights == 'conditioned' else 'fixed weights'}")

    def init_params(self, key: jax.Array) -> dict:
        """Fresh {"actor", "critic"} parameters for this config's env."""
        return self.agent.init_params(key, self.raw_env.obs_size, self.critic_size)

    def init(self, key: jax.Array) -> RunnerState:
        c = self.config
        k_params, k_env, key = jax.random.split(key, 3)
        params = self.init_params(k_params)
        obs, env_state = jax.vmap(self.env.reset, (0, None))(
            jax.random.split(k_env, c.num_envs), self.env_params)
        gs = jax.vmap(self.env.global_state, (0, None))(env_state, self.env_params)
        h_a, h_c = self.agent.init_hidden(c.num_envs)
        carry = EnvCarry(env_state=env_state, obs=obs, critic_obs=self.agent.critic_input(obs, gs),
                         starts=jnp.ones((c.num_envs,), bool), hidden_actor=h_a,
                         hidden_critic=h_c)
        return RunnerState(params=params, opt_state=self.optimizer.init(params), env=carry,
                           key=key, update=jnp.zeros((), jnp.int32))

    def update(self, state: RunnerState) -> tuple[RunnerState, dict]:
        """One rollout and PPO update; returns metrics (scalars) for this update."""
        c = self.config
        key, k_roll, k_upd = jax.random.split(state.key, 3)
        carry, tr, last_value = rollout(self.agent, self.env, state.params, self.env_params,
                                        state.env, k_roll, c.num_steps)
        batch = make_batch(tr, last_value, c.ppo, self.advantage_weights(tr),
                           scale_objectives=c.objective_scale == "batch",
                           **self.advantage_groups(tr))
        params, opt_state, stats = ppo_update(self.agent, self.optimizer, state.params,
                                              state.opt_state, batch, k_upd, c.ppo,
                                              c.sequence_length)
        metrics = rollout_metrics(tr.info, self.raw_env)
        metrics.update({k: v.mean() for k, v in stats.items()
                        if k != "ratio_max_deviation"})
        metrics["first_ratio_deviation"] = stats["ratio_max_deviation"][0, 0]
        metrics["value_mean"] = tr.value.mean()
        new = RunnerState(params=params, opt_state=opt_state, env=carry, key=key,
                          update=state.update + 1)
        return new, metrics

    def advantage_weights(self, tr) -> jax.Array | None:
        """ω for the vector critic's advantage ω·A: the episode's own ω per step (T, E, R)
        when conditioned, else the env's fixed reward_weights (R,); None: scalar critic."""
        if not self.agent.vector_critic:
            return None
        if self.config.weights == "conditioned":
            return tr.info["reward_weights"]
        return jnp.asarray(self.env_params.reward_weights, jnp.float32)

    def advantage_groups(self, tr) -> dict:
        """make_batch's groups: with advantage_groups = "largest_weight", each step's episode's
        largest weight, (T, E) of R groups; else none (one group)."""
        if self.config.advantage_groups == "batch":
            return {}
        weights = tr.info["reward_weights"]
        return {"groups": jnp.argmax(weights, -1), "num_groups": weights.shape[-1]}

    def run(self, state: RunnerState, num_updates: int) -> tuple[RunnerState, dict]:
        """num_updates updates in one lax.scan; metrics stacked to (num_updates,)."""
        return jax.lax.scan(lambda s, _: self.update(s), state, None, num_updates)


def weight_distribution(config: Config) -> WeightDistribution:
    return WeightDistribution(config.weights_distribution, config.weights_concentration,
                              config.weights_low, config.weights_high, config.weights_corners)


def rollout_metrics(info: dict, env) -> dict:
    """Means over the episodes that ended in this rollout (NaN-free: 0 when none ended): the
    return, each reward component as r_<name>, success and crash rates, and the env's logged
    episode metrics by name."""
    done = info["episode_done"].astype(jnp.float32)  # (T, E)
    count = done.sum()
    ep = info["episode"]

    def mean(x):
        x = x.astype(jnp.float32)
        w = done.reshape(done.shape + (1,) * (x.ndim - 2))
        return (x * w).sum((0, 1)) / jnp.maximum(count, 1.0)

    comps = mean(ep["components"])
    out = {
        "episodes": count,
        "return": mean(ep["return"]),
        **{f"r_{name}": comps[i] for i, name in enumerate(env.reward_components)},
        "success_rate": mean(ep["arrivals"]),
        "team_success": mean(ep["success"]),
        "crash_rate": mean(ep["crashes"]),
        "episode_length": mean(ep["length"]),
        "step_reward": info["reward_components"].sum(-1).mean(),
    }
    out.update({name: mean(ep[name]) for name, m in env.episode_metrics.items()
                if m.logged and m.shape == ()})
    if "shield_steps" in out:  # the safety filter's share of flying UAV-steps
        out["shield_rate"] = out["shield_steps"] / jnp.maximum(out["flying_steps"], 1.0)
    return out


def make_train(config: Config, env=None, env_params=None
               ) -> Callable[[jax.Array], tuple[RunnerState, dict]]:
    """train(key) -> (final RunnerState, metrics stacked over all num_updates updates).

    Pure and jittable; `jax.jit(jax.vmap(train))(keys)` trains one seed per key. env and
    env_params as in `Trainer`.
    """
    trainer = Trainer(config, env, env_params)

    def train(key: jax.Array):
        return trainer.run(trainer.init(key), config.num_updates)

    return train
