"""jaxuav against CrazyRL's fully-jitted MAPPO at CrazyRL's sizes, timed in alternation.

CrazyRL's own `learning/fulljax/mappo_fulljax.py` (a CrazyRL checkout; its Catch env with 4
drones, tanh MLPs of 2 x 256, a Gaussian policy, a centralised critic, 2 epochs x 2
minibatches) at 16 envs x 128 steps, against jaxuav's trainer at the same sizes
(`CRAZYRL_SIZES` of train_throughput.py) on RendezvousEnv with 4 agents (obs 12, global state
52, 2-d actions: as small as Catch, so the trainers are what differs) and on jaxuav's own UAV
env with 4 UAVs. The networks are the same: two hidden layers of 256 (jaxuav's rnn = "none"
with rnn_size = 0), a Gaussian head with a state-independent standard deviation.

Each side runs in a fresh interpreter, one after the other, in ABBA order over --pairs pairs;
the ratio within a pair is what means something on a machine whose speed drifts. Each side
compiles its program (timed apart), runs it once to warm up, then times it (best of
--repeats): for CrazyRL its whole `train` (env reset and --updates updates in its lax.scan),
for jaxuav a chunk of --updates updates. CrazyRL's modules for real drones, rendering and
plotting (cflib, pygame, expt) are replaced by empty stand-ins where they are not installed:
the jitted trainer does not touch them. Its env needs `jax_dataclasses`.

    git clone https://github.com/ffelten/CrazyRL
    python benchmarks/crazyrl_side_by_side.py --checkout CrazyRL [--pairs 3]
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import statistics
import subprocess
import sys
import types

HERE = os.path.dirname(os.path.abspath(__file__))
NUM_ENVS, NUM_STEPS = 16, 128  # the sizes of the comparison (CrazyRL's default: 128 x 10)


def _stand_in(name: str) -> None:
    """An empty module (and its parents) whose every attribute is a do-nothing class."""
    parts = name.split(".")
    for i in range(1, len(parts) + 1):
        full = ".".join(parts[:i])
        if full not in sys.modules:
            module = types.ModuleType(full)
            module.__path__ = []  # a package, so submodules import
            module.__getattr__ = lambda attr: type(attr, (), {})
            sys.modules[full] = module


def _import_crazyrl(checkout: str):
    """CrazyRL's mappo_fulljax module, stand-ins for what it imports but never runs."""
    sys.path.insert(0, os.path.abspath(checkout))
    for _ in range(20):
        try:
            return importlib.import_module("learning.fulljax.mappo_fulljax")
        except ModuleNotFoundError as err:
            if err.name in ("jax_dataclasses",) or err.name.startswith(("crazy_rl", "learning")):
                raise
            _stand_in(err.name)
    raise ImportError("CrazyRL's imports could not be satisfied")


def time_crazyrl(checkout: str, updates: int, repeats: int) -> dict:
    import jax

    module = _import_crazyrl(checkout)
    argv, sys.argv = sys.argv, ["mappo_fulljax", "--num-envs", str(NUM_ENVS), "--num-steps",
                                str(NUM_STEPS), "--total-timesteps",
                                str(updates * NUM_ENVS * NUM_STEPS)]
    try:
        args = module.parse_args()
    finally:
        sys.argv = argv
    sys.path.insert(0, HERE)
    from common import compile_and_time

    compile_s, best = compile_and_time(jax.jit(module.make_train(args)),
                                       (jax.random.PRNGKey(args.seed), None), repeats)
    return {"side": "CrazyRL", "compile_s": compile_s, "run_s": best,
            "env_steps_per_s": updates * NUM_ENVS * NUM_STEPS / best,
            "sizes": {"num_envs": args.num_envs, "num_steps": args.num_steps,
                      "update_epochs": args.update_epochs,
                      "num_minibatches": args.num_minibatches}}


def time_jaxuav(updates: int, repeats: int) -> dict:
    sys.path.insert(0, HERE)
    from train_throughput import crazyrl_cases, measure

    out = {"side": "jaxuav"}
    for case in crazyrl_cases():
        r = measure(case, updates, repeats)
        out[case.get("env.id", "UAV-v0")] = {k: r[k] for k in ("compile_s", "run_s",
                                                               "env_steps_per_s")}
    return out


def run_side(side: str, args) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), "--side", side, "--checkout",
           args.checkout, "--updates", str(args.updates), "--repeats", str(args.repeats)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkout", required=True, help="a CrazyRL checkout (its root folder)")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--updates", type=int, default=4, help="updates per timed run")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--side", choices=["jaxuav", "CrazyRL"], help=argparse.SUPPRESS)
    ap.add_argument("--out", default=os.path.join(HERE, "results", "crazyrl_side_by_side.json"))
    args = ap.parse_args()
    script = os.path.join(args.checkout, "learning", "fulljax", "mappo_fulljax.py")
    if not os.path.isfile(script):
        sys.exit(f"--checkout: no {script}; pass the root of a CrazyRL checkout")
    if args.side:
        r = (time_jaxuav(args.updates, args.repeats) if args.side == "jaxuav"
             else time_crazyrl(args.checkout, args.updates, args.repeats))
        print(json.dumps(r))
        return

    sys.path.insert(0, HERE)
    from common import write_results

    print(f"{'pair':>4} {'CrazyRL steps/s':>15} {'Rendezvous':>11} {'ratio':>6} "
          f"{'UAV env':>9} {'ratio':>6}")
    pairs = []
    for i in range(args.pairs):
        order = ["jaxuav", "CrazyRL"] if i % 2 == 0 else ["CrazyRL", "jaxuav"]
        got = {side: run_side(side, args) for side in order}
        base = got["CrazyRL"]["env_steps_per_s"]
        ratios = {env: got["jaxuav"][env]["env_steps_per_s"] / base
                  for env in ("Rendezvous-v0", "UAV-v0")}
        pairs.append({"order": order, **got, "ratios": ratios})
        print(f"{i:>4} {base:>15,.0f} "
              f"{got['jaxuav']['Rendezvous-v0']['env_steps_per_s']:>11,.0f} "
              f"{ratios['Rendezvous-v0']:>6.2f} {got['jaxuav']['UAV-v0']['env_steps_per_s']:>9,.0f}"
              f" {ratios['UAV-v0']:>6.2f}", flush=True)
    for env in ("Rendezvous-v0", "UAV-v0"):
        r = [p["ratios"][env] for p in pairs]
        print(f"{env}: ratio median {statistics.median(r):.2f}, range {min(r):.2f}-"
              f"{max(r):.2f} over {len(r)} pairs")
    write_results(args.out, {"updates": args.updates, "repeats": args.repeats,
                             "num_envs": NUM_ENVS, "num_steps": NUM_STEPS, "pairs": pairs})


if __name__ == "__main__":
    main()
