"""Where one training update's time goes: the env alone, the rollout (env, sensing and the
actor's and critic's forward passes), and the PPO update (GAE, epochs x minibatches), each
compiled and timed on its own at a case's sizes.

    python benchmarks/update_split.py                 # CrazyRL's sizes, RendezvousEnv and UAV env
    python benchmarks/update_split.py --case default  # the default config

The env alone is `num_steps` steps of the auto-resetting, vmapped env under random actions;
the rollout is `jaxuav.mappo.rollout.rollout`; the update is `make_batch` + `ppo_update` on
that rollout's transitions. Each: compile timed apart, one warm-up run, best of --repeats.
"""

from __future__ import annotations

import argparse

import jax

from jaxuav.config import load
from jaxuav.mappo.update import make_batch, ppo_update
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
    return out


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
    write_results(args.out, {"results": rows})


if __name__ == "__main__":
    main()
