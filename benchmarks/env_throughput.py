"""Environment throughput: jitted lax.scan of the vmapped, auto-resetting step.

Random uniform actions; the observation, reward and done flags are consumed so XLA cannot drop
them. Compile time is measured separately from the steady state (best of several timed runs
after a warm-up run).

    python benchmarks/env_throughput.py [--envs 16 256 4096] [--uavs 2 4 8] [--steps 200]
        [--env-id UAV-v0 UAV-x500-v0] [--rounds 1]

Several --env-id are measured side by side, alternating within each round, so a drift of the
machine's speed falls on all of them alike.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from jaxuav import registry
from jaxuav.env import AutoResetWrapper
from common import default_out, write_results  # benchmarks/common.py


def make_rollout(num_envs: int, num_uavs: int, num_steps: int, env_id: str = "UAV-v0"):
    raw, params = registry.make(env_id, num_uavs=num_uavs)
    env = AutoResetWrapper(raw)

    def rollout(key):
        key, k_reset = jax.random.split(key)
        _, state = jax.vmap(env.reset, (0, None))(jax.random.split(k_reset, num_envs), params)

        def body(carry, _):
            state, key, checksum = carry
            key, k_act, k_step = jax.random.split(key, 3)
            action = jax.random.uniform(k_act, (num_envs, num_uavs, 3), minval=-1.0, maxval=1.0)
            obs, state, reward, done, _ = env.step_envs(
                jax.random.split(k_step, num_envs), state, action, params)
            checksum = checksum + jnp.sum(obs) + jnp.sum(reward) + jnp.sum(done)
            return (state, key, checksum), None

        (_, _, checksum), _ = jax.lax.scan(body, (state, key, jnp.zeros(())), None, num_steps)
        return checksum

    return jax.jit(rollout)


def measure(num_envs: int, num_uavs: int, num_steps: int, repeats: int = 3,
            env_id: str = "UAV-v0") -> dict:
    fn = make_rollout(num_envs, num_uavs, num_steps, env_id)
    key = jax.random.key(0)
    t0 = time.perf_counter()
    compiled = fn.lower(key).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(key))  # warm-up: first runs pay allocation and thread start
    best = float("inf")
    for i in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(jax.random.key(i + 1)))
        best = min(best, time.perf_counter() - t0)
    env_steps = num_envs * num_steps
    return {"env_id": env_id, "num_envs": num_envs, "num_uavs": num_uavs, "num_steps": num_steps,
            "compile_s": compile_s, "run_s": best, "env_steps_per_s": env_steps / best,
            "uav_steps_per_s": env_steps * num_uavs / best,
            "us_per_uav_step": 1e6 * best / (env_steps * num_uavs)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, nargs="+", default=[16, 256, 4096])
    ap.add_argument("--uavs", type=int, nargs="+", default=[2, 4, 8])
    ap.add_argument("--steps", type=int, default=200, help="steps per timed scan (per env)")
    ap.add_argument("--env-id", nargs="+", default=["UAV-v0"], help="registered UAV worlds")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--out", default=default_out(__file__, "env_throughput.json"))
    args = ap.parse_args()
    rows = []
    print(f"{'env':<14} {'envs':>6} {'uavs':>4} {'compile s':>9} {'env-steps/s':>13} "
          f"{'UAV-steps/s':>13} {'µs/UAV-step':>11}")
    for round_ in range(args.rounds):
        for num_uavs in args.uavs:
            for num_envs in args.envs:
                # Keep each timed run around 10^6 env steps at most so large batches stay quick.
                steps = max(10, min(args.steps, 1_000_000 // num_envs))
                for env_id in args.env_id:
                    r = {**measure(num_envs, num_uavs, steps, env_id=env_id), "round": round_}
                    rows.append(r)
                    print(f"{env_id:<14} {num_envs:>6} {num_uavs:>4} {r['compile_s']:>9.2f} "
                          f"{r['env_steps_per_s']:>13,.0f} {r['uav_steps_per_s']:>13,.0f} "
                          f"{r['us_per_uav_step']:>11.3f}", flush=True)
    write_results(args.out, {"results": rows})


if __name__ == "__main__":
    main()
