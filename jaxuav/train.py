"""Training: `make_train(config) -> train(key)`, and `python -m jaxuav.train`.

One update = a rollout of num_steps over num_envs envs, GAE, then update_epochs x
num_minibatches PPO steps on recurrent sequences of chunk_length steps; `train` scans over all
updates in one compiled program, and `jax.jit(jax.vmap(train))(keys)` trains several seeds at
once.

Env protocol: any object with `reset(key, params) -> (obs (N, O), state)`,
`step(key, state, action (N, A), params) -> (obs, state, reward (N,), done (N,), info)`,
`observe(state, params)`, `global_state(state, params) -> (N, C)`, `default_params`,
`num_uavs`, `obs_size`, `global_state_size`, whose state has `arrived` and `crashed` (N,), and
whose info has "terminated", "truncated" and "reward_components" (N, 3). It is wrapped in
`AutoResetWrapper` here.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxuav.config import Config, ConfigError
from jaxuav.env import AutoResetWrapper, UAVEnv
from jaxuav.mappo.agent import Agent, make_agent
from jaxuav.mappo.rollout import EnvCarry, rollout
from jaxuav.mappo.update import make_batch, ppo_update


@struct.dataclass
class RunnerState:
    """Everything training needs to continue exactly: a checkpoint saves all of it."""

    params: dict
    opt_state: Any
    env: EnvCarry
    key: jax.Array
    update: jax.Array  # () int32, updates done


def make_env(config: Config) -> UAVEnv:
    e = config.env
    return UAVEnv(num_uavs=e.num_uavs, num_obstacles=e.num_obstacles, grid_size=e.grid_size,
                  num_neighbours=e.num_neighbours,
                  num_obstacles_observed=e.num_obstacles_observed, patch_half=e.patch_half,
                  num_rays=e.num_rays)


def make_optimizer(config: Config) -> optax.GradientTransformation:
    steps = config.num_updates * config.update_epochs * config.num_minibatches
    lr = optax.linear_schedule(config.lr, 0.0, steps) if config.anneal_lr else config.lr
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm),
                       optax.adam(lr, eps=1e-5))


class Trainer:
    """The pure pieces of training for one seed: init, one update, a chunk of updates."""

    def __init__(self, config: Config, env=None):
        self.config = config
        self.raw_env = env if env is not None else make_env(config)
        self.env = AutoResetWrapper(self.raw_env)
        self.env_params = config.env_params() if env is None else self.raw_env.default_params
        self.agent: Agent = make_agent(config)
        self.optimizer = make_optimizer(config)
        n = self.raw_env.num_uavs
        self.critic_size = (self.raw_env.global_state_size if self.agent.centralised
                            else self.raw_env.obs_size)
        if n != config.env.num_uavs:
            raise ConfigError([f"env.num_uavs: config says {config.env.num_uavs} but the "
                               f"env has {n} UAVs"])

    def init(self, key: jax.Array) -> RunnerState:
        c = self.config
        k_params, k_env, key = jax.random.split(key, 3)
        params = self.agent.init_params(k_params, self.raw_env.obs_size, self.critic_size)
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
        batch = make_batch(tr, last_value, c)
        params, opt_state, stats = ppo_update(self.agent, self.optimizer, state.params,
                                              state.opt_state, batch, k_upd, c)
        metrics = rollout_metrics(tr.info)
        metrics.update({k: v.mean() for k, v in stats.items()
                        if k != "ratio_max_deviation"})
        metrics["first_ratio_deviation"] = stats["ratio_max_deviation"][0, 0]
        metrics["value_mean"] = tr.value.mean()
        new = RunnerState(params=params, opt_state=opt_state, env=carry, key=key,
                          update=state.update + 1)
        return new, metrics

    def run(self, state: RunnerState, num_updates: int) -> tuple[RunnerState, dict]:
        """num_updates updates in one lax.scan; metrics stacked to (num_updates,)."""
        return jax.lax.scan(lambda s, _: self.update(s), state, None, num_updates)


def rollout_metrics(info: dict) -> dict:
    """Means over the episodes that ended in this rollout (NaN-free: 0 when none ended)."""
    done = info["episode_done"].astype(jnp.float32)  # (T, E)
    count = done.sum()
    ep = info["episode"]

    def mean(x):
        x = x.astype(jnp.float32)
        w = done.reshape(done.shape + (1,) * (x.ndim - 2))
        return (x * w).sum((0, 1)) / jnp.maximum(count, 1.0)

    comps = mean(ep["components"])
    causes = mean(ep["crash_causes"])
    return {
        "episodes": count,
        "return": mean(ep["return"]),
        "r_time": comps[0], "r_safety": comps[1], "r_coverage": comps[2],
        "success_rate": mean(ep["arrivals"]),
        "team_success": mean(ep["success"]),
        "crash_rate": mean(ep["crashes"]),
        "crash_ground": causes[0], "crash_obstacle": causes[1], "crash_uav": causes[2],
        "coverage": mean(ep["coverage"]),
        "episode_length": mean(ep["length"]),
        "step_reward": info["reward_components"].sum(-1).mean(),
    }


def make_train(config: Config, env=None) -> Callable[[jax.Array], tuple[RunnerState, dict]]:
    """train(key) -> (final RunnerState, metrics stacked over all num_updates updates).

    Pure and jittable; `jax.jit(jax.vmap(train))(keys)` trains one seed per key.
    """
    trainer = Trainer(config, env)

    def train(key: jax.Array):
        return trainer.run(trainer.init(key), config.num_updates)

    return train


def main(argv: list[str] | None = None) -> int:
    from jaxuav.checkpoint import CheckpointError
    from jaxuav.runner import run_training

    ap = argparse.ArgumentParser(
        prog="python -m jaxuav.train",
        description="Train MAPPO on the multi-UAV environment. With no arguments, trains the "
                    "default config (configs/default.toml's values) to completion.")
    ap.add_argument("--config", help="TOML config file (see configs/)")
    ap.add_argument("--out", help="run directory (default: runs/<time>)")
    ap.add_argument("--resume", metavar="RUN_DIR", help="continue a run from its checkpoint")
    ap.add_argument("--max-updates", type=int, metavar="N",
                    help="stop (with a checkpoint) after N more updates; resume later")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--help-config", action="store_true", help="list every config key")
    ap.add_argument("overrides", nargs="*", help="key=value, e.g. lr=3e-4 env.num_uavs=8")
    args = ap.parse_intermixed_args(argv)
    if args.help_config:
        from jaxuav.config import describe
        print(describe())
        return 0
    try:
        return run_training(args.config, args.overrides, out=args.out, resume=args.resume,
                            progress=not args.no_progress, max_updates=args.max_updates)
    except (ConfigError, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
