"""Training throughput: compile time and env steps per second of the full update.

One factor at a time around the default run (1 seed, 16 envs, rnn=both, 4 UAVs): seeds
(1, 4, 8, 16; a host loop over one compiled single-seed program, lax.map inside one program,
and vmap), envs (16, 64, 256), recurrent training sequences (10-step chunks, whole
rollouts), rnn (both, none), UAVs (2, 4, 8), the safety filter in training (shield=train) and
weight conditioning (weights=conditioned, with its vector critic), and JaxMARL MAPPO-RNN's
default sizes (`JAXMARL_SIZES`: 3 UAVs, 128-step rollouts, GRU of 128, 4 x 4 minibatches) with
whole-rollout BPTT as JaxMARL trains (chunk 0) and with 16-step chunks, and CrazyRL's MAPPO
sizes (`CRAZYRL_SIZES`: no RNN, tanh MLPs of 2 x 256, 16 envs x 128, 2 x 2) on the UAV env and on
RendezvousEnv with 4 agents (`--crazyrl`: only those).
Each case compiles a chunk of updates, runs it once to warm up, then times it (best of
--repeats). FLOPs are counted from the layer sizes (`network_flops`: the matmuls of the rollout's
forward passes and of every epoch's forward and backward passes, backward = 2 x forward; XLA's
own cost analysis counts a loop body once, so it cannot be used here), and the fraction of
--peak-gflops shows how close the program gets to the machine.

    python benchmarks/train_throughput.py [--quick] [--updates 2] [--repeats 2]
    python benchmarks/train_throughput.py --only shield=train weights=conditioned
    python benchmarks/train_throughput.py --crazyrl
"""

from __future__ import annotations

import argparse
import time

import jax

from jaxuav.config import load
from jaxuav.mappo.trainer import Trainer
from jaxuav.registry import make_env
from jaxuav.host.compiled import Chunk, CompileCache, initial_state
from common import default_out, write_results  # benchmarks/common.py

BASE = {"num_seeds": 1, "num_envs": 16, "rnn": "both", "env.num_uavs": 4,
        "seed_mode": "sequential", "chunk_length": load(None).chunk_length,
        "shield": "off", "weights": "fixed"}


# JaxMARL's baselines/MAPPO/mappo_rnn_mpe.py defaults (num_envs 16 is BASE's), on 3 UAVs.
JAXMARL_SIZES = {"num_steps": 128, "update_epochs": 4, "num_minibatches": 4, "fc_size": 128,
                 "rnn_size": 128, "cell": "gru", "env.num_uavs": 3}


# CrazyRL's fully-jitted MAPPO (learning/fulljax/mappo_fulljax.py): no RNN, tanh MLPs of
# 2 x 256 (rnn_size 0: no middle layer), 16 envs x 128 steps, 2 epochs x 2 minibatches, 4 drones.
CRAZYRL_SIZES = {"rnn": "none", "fc_size": 256, "rnn_size": 0, "activation": "tanh",
                 "num_steps": 128, "update_epochs": 2, "num_minibatches": 2,
                 "chunk_length": 0}


def crazyrl_cases() -> list[dict]:
    """CrazyRL's sizes on the UAV env (4 UAVs) and on RendezvousEnv with 4 agents (obs 12,
    global state 52, 2-d actions: as small as CrazyRL's Catch)."""
    rendezvous = {k: v for k, v in BASE.items() if k != "env.num_uavs"}
    return [dict(BASE, **CRAZYRL_SIZES),
            dict(rendezvous, **CRAZYRL_SIZES, **{"env.id": "Rendezvous-v0",
                                                 "env.num_agents": 4})]


def cases(quick: bool) -> list[dict]:
    out = [dict(BASE)]
    seeds = [8] if quick else [4, 8, 16]
    out += [dict(BASE, num_seeds=s, seed_mode=m) for s in seeds
            for m in ("sequential", "map", "vmap")]
    out += [dict(BASE, num_envs=e) for e in ([64] if quick else [64, 256])]
    out += [dict(BASE, chunk_length=0), dict(BASE, rnn="none")]
    out += [dict(BASE, **{"env.num_uavs": n}) for n in ([8] if quick else [2, 8])]
    out += [dict(BASE, shield="train"), dict(BASE, weights="conditioned")]
    out += [dict(BASE, **JAXMARL_SIZES, chunk_length=c) for c in (0, 16)]
    return out + crazyrl_cases()


def _value(text: str):
    return int(text) if text.lstrip("-").isdigit() else text


def network_flops(config, obs_size: int, critic_size: int) -> float:
    """Matmul FLOPs of the networks per env step of training (rollout + all epochs)."""
    h, f, n = config.rnn_size, config.fc_size, make_env(config).num_agents
    gates = {"lstm": 4, "gru": 3}[config.cell]

    def torso(inp: int, recurrent: bool) -> float:
        if not recurrent and h == 0:  # FC -> FC, no middle layer
            return 2.0 * (inp * f + f * f)
        middle = (f * gates * h + h * gates * h) if recurrent else f * h
        return 2.0 * (inp * f + middle + h * f)

    actor = torso(obs_size, config.rnn in ("both", "actor")) + 2.0 * f * 3
    critic = torso(critic_size, config.rnn in ("both", "critic")) + 2.0 * f
    k = 1 if config.critic == "centralised" else n
    forward = n * actor + k * critic
    return forward * (1 + 3 * config.update_epochs)


def measure(case: dict, updates: int, repeats: int) -> dict:
    overrides = [f"{k}={v}" for k, v in case.items()]
    config = load(None, overrides + [f"total_timesteps={10**9}"])
    trainer = Trainer(config)
    state = initial_state(CompileCache(), trainer, config)  # laid over config.devices
    t0 = time.perf_counter()
    compiled = Chunk(trainer, config.seed_mode, updates, state)
    compile_s = time.perf_counter() - t0
    state, _ = compiled(state, trainer.env_params)  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        state, metrics = compiled(state, trainer.env_params)
        jax.block_until_ready(metrics)
        best = min(best, time.perf_counter() - t0)
    steps = updates * config.env_steps_per_update * config.num_seeds
    flops_per_step = network_flops(config, trainer.raw_env.obs_size, trainer.critic_size)
    return dict(case, compile_s=compile_s, run_s=best, env_steps_per_s=steps / best,
                env_steps_per_s_per_seed=steps / best / config.num_seeds,
                gflops_per_s=flops_per_step * steps / best / 1e9,
                flops_per_env_step=flops_per_step)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=2, help="updates per timed chunk")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="fewer cases")
    ap.add_argument("--crazyrl", action="store_true",
                    help="only CrazyRL's sizes (the UAV env and RendezvousEnv)")
    ap.add_argument("--only", nargs="+", metavar="KEY=VALUE",
                    help="time only the base case and the base case with each of these "
                         "changes (KEY=VALUE,KEY=VALUE for several keys at once), e.g. "
                         "--only shield=train num_seeds=8,seed_mode=vmap")
    ap.add_argument("--peak-gflops", type=float, default=120.0,
                    help="the machine's small-matmul GFLOP/s, for the fraction column")
    ap.add_argument("--out", default=default_out(__file__, "train_throughput.json"))
    args = ap.parse_args()
    head = (f"{'seeds':>5} {'mode':>10} {'envs':>5} {'rnn':>5} {'chunk':>5} {'uavs':>4} "
            f"{'compile s':>9} "
            f"{'steps/s':>9} {'per seed':>9} {'GFLOP/s':>8} {'of peak':>7}  other")
    print(head)
    rows = []
    chosen = crazyrl_cases() if args.crazyrl else cases(args.quick) if not args.only else [
        dict(BASE)] + [
        dict(BASE, **{k: _value(v) for k, v in (kv.split("=", 1) for kv in o.split(","))})
        for o in args.only]
    for case in chosen:
        r = measure(case, args.updates, args.repeats)
        rows.append(r)
        print(f"{r['num_seeds']:>5} {r['seed_mode']:>10} {r['num_envs']:>5} {r['rnn']:>5} "
              f"{r['chunk_length']:>5} {r.get('env.num_uavs', r.get('env.num_agents')):>4} "
              f"{r['compile_s']:>9.1f} "
              f"{r['env_steps_per_s']:>9,.0f} "
              f"{r['env_steps_per_s_per_seed']:>9,.0f} {r['gflops_per_s']:>8.1f} "
              f"{r['gflops_per_s'] / args.peak_gflops:>7.0%}  "
              f"{'shield=train ' if r['shield'] == 'train' else ''}"
              f"{'weights=conditioned' if r['weights'] == 'conditioned' else ''}"
              f"{'JaxMARL sizes' if JAXMARL_SIZES.items() <= r.items() else ''}"
              f"{'CrazyRL sizes ' if CRAZYRL_SIZES.items() <= r.items() else ''}"
              f"{r.get('env.id', '')}", flush=True)
    write_results(args.out, {"updates_per_chunk": args.updates, "results": rows})


if __name__ == "__main__":
    main()
