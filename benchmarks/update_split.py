"""Where one training update's time goes: the env alone, the rollout (env, sensing and the
actor's and critic's forward passes), and the PPO update (GAE, epochs x minibatches), each
compiled and timed on its own at a case's sizes.

    python benchmarks/update_split.py                 # CrazyRL's sizes, RendezvousEnv and UAV env
    python benchmarks/update_split.py --case default  # the default config

The env alone is `num_steps` steps of the auto-resetting, vmapped env under random actions;
the rollout is `jaxuav.mappo.rollout.rollout`; the update is `make_batch` + `ppo_update` on
that rollout's transitions. Each: compile timed apart, one warm-up run, best of --repeats.

The floor: one minibatch's gradient and optimizer step is compiled alone, XLA counts its
floating-point operations (`cost_analysis`), and a plain matrix product at the networks' widest
layer (minibatch samples x fc_size x fc_size) measures what this CPU does per second. The
update's FLOPs at that rate are the time no layout or bookkeeping change can go below.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import optax

from jaxuav.config import load
from jaxuav.mappo.update import loss_fn, make_batch, ppo_update, to_sequences
from jaxuav.mappo.rollout import rollout
from jaxuav.mappo.trainer import Trainer
from common import compile_and_time, default_out, write_results  # benchmarks/common.py
from train_throughput import crazyrl_cases


def split(case: dict, repeats: int) -> dict:
    config = load(None, [f"{k}={v}" for k, v in case.items()])
    trainer = Trainer(config)
    state = trainer.init(jax.random.key(0))
    c = config

    def env_only(carry, key):
        env, params = trainer.env, trainer.env_params

        def body(env_state, k):
            k_act, k_step = jax.random.split(k)
            action = jax.random.uniform(k_act, carry.obs.shape[:2] + (
                trainer.agent.actor.action_size,), minval=-1.0, maxval=1.0)
            out = env.step_envs(jax.random.split(k_step, c.num_envs), env_state, action, params)
            return out[1], out[2].sum()

        return jax.lax.scan(body, carry.env_state, jax.random.split(key, c.num_steps))[1].sum()

    def roll(params, carry, key):
        return rollout(trainer.agent, trainer.env, params, trainer.env_params, carry, key,
                       c.num_steps)

    def update(params, opt_state, tr, last_value, key):
        batch = make_batch(tr, last_value, c.ppo, trainer.advantage_weights(tr),
                           scale_objectives=c.objective_scale == "batch")
        return ppo_update(trainer.agent, trainer.optimizer, params, opt_state, batch, key,
                          c.ppo, c.sequence_length)

    key = jax.random.key(1)
    _, tr, last_value = jax.jit(roll)(state.params, state.env, key)
    parts = {"env alone": (jax.jit(env_only), (state.env, key)),
             "rollout": (jax.jit(roll), (state.params, state.env, key)),
             "PPO update": (jax.jit(update), (state.params, state.opt_state, tr, last_value,
                                                key)),
             "whole update": (jax.jit(trainer.update), (state,))}
    out = {"case": case, "env_steps_per_update": c.env_steps_per_update}
    for name, (fn, args) in parts.items():
        compile_s, run_s = compile_and_time(fn, args, repeats)
        out[name] = {"compile_s": compile_s, "run_ms": 1e3 * run_s}
    out["floor"] = floor(trainer, state, tr, last_value, repeats)
    return out


def floor(trainer: Trainer, state, tr, last_value, repeats: int) -> dict:
    """One minibatch's gradient + optimizer step timed alone with its FLOPs (XLA's count), the
    CPU's matrix-product rate at the widest layer, and the update's FLOPs at that rate."""
    c = trainer.config
    batch = to_sequences(make_batch(tr, last_value, c.ppo, trainer.advantage_weights(tr),
                                    scale_objectives=c.objective_scale == "batch"),
                         c.sequence_length)
    per_mb = batch.tr.reward.shape[1] // c.num_minibatches
    mb = jax.tree.map(lambda x: x[:, :per_mb], batch)

    def step(params, opt_state, mb):
        (_, stats), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, trainer.agent,
                                                                      mb, c.ppo)
        updates, opt_state = trainer.optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, stats

    args = (state.params, state.opt_state, mb)
    flops = _flops(jax.jit(step), args)
    _, step_s = compile_and_time(jax.jit(step), args, repeats)
    samples = per_mb * c.sequence_length * trainer.raw_env.num_agents
    width = c.network.fc_size
    a = jnp.ones((samples, width), jnp.float32)
    b = jnp.ones((width, width), jnp.float32)
    _, gemm_s = compile_and_time(jax.jit(jnp.matmul), (a, b), repeats)
    gemm_rate = 2 * samples * width * width / gemm_s
    steps = c.update_epochs * c.num_minibatches
    return {"minibatch_step_ms": 1e3 * step_s, "minibatch_gflop": flops / 1e9,
            "minibatch_gflop_per_s": flops / step_s / 1e9,
            "gemm_shape": [samples, width, width], "gemm_gflop_per_s": gemm_rate / 1e9,
            "update_floor_ms": 1e3 * steps * flops / gemm_rate, "minibatch_steps": steps}


def _flops(jitted, args: tuple) -> float:
    """XLA's count of floating-point operations of one compiled program (no loops inside)."""
    cost = jitted.lower(*args).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return float(cost["flops"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=["crazyrl", "default"], default="crazyrl")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=default_out(__file__, "update_split.json"))
    args = ap.parse_args()
    chosen = crazyrl_cases() if args.case == "crazyrl" else [{}]
    rows = []
    print(f"{'env':<14} {'part':<13} {'compile s':>9} {'ms':>8} {'of update':>9}")
    for case in chosen:
        r = split(case, args.repeats)
        rows.append(r)
        whole = r["whole update"]["run_ms"]
        for part in ("env alone", "rollout", "PPO update", "whole update"):
            print(f"{case.get('env.id', 'UAV-v0'):<14} {part:<13} "
                  f"{r[part]['compile_s']:>9.1f} {r[part]['run_ms']:>8.1f} "
                  f"{r[part]['run_ms'] / whole:>9.0%}", flush=True)
        f = r["floor"]
        print(f"{'':<14} one minibatch step {f['minibatch_step_ms']:.1f} ms, "
              f"{f['minibatch_gflop']:.3f} GFLOP ({f['minibatch_gflop_per_s']:.0f} GFLOP/s); "
              f"matmul {'x'.join(map(str, f['gemm_shape']))}: {f['gemm_gflop_per_s']:.0f} "
              f"GFLOP/s; update floor {f['update_floor_ms']:.1f} ms "
              f"({f['minibatch_steps']} steps)", flush=True)
    write_results(args.out, {"results": rows})


if __name__ == "__main__":
    main()
