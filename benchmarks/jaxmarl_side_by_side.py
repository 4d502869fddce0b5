"""jaxuav against JaxMARL's MAPPO-RNN at identical sizes, timed in alternation.

JaxMARL's own training script (`baselines/MAPPO/mappo_rnn_mpe.py` of a JaxMARL checkout, on its
MPE simple_spread with 3 agents, its config file's defaults) and jaxuav at the same sizes
(`JAXMARL_SIZES` of train_throughput.py: 16 envs, 128-step rollouts, 4 epochs x 4 minibatches,
FC and GRU of 128, 3 UAVs, whole-rollout BPTT as JaxMARL trains) each run in a fresh
interpreter, one after the other, in ABBA order over --pairs pairs. This machine's speed drifts
by tens of percent over minutes, so the figure that means something is the ratio within a
pair, not either rate alone.

Each side compiles its training program (timed apart), runs it once to warm up, then times it
(best of --repeats). For JaxMARL the program is its whole `train`: network init, env reset and
--updates updates in its lax.scan, with its per-update logging callback. Its command-line and
logging libraries (hydra, omegaconf, wandb) are replaced by no-op stand-ins when they are not
installed: they only parse its config and log, and its config disables wandb. For jaxuav the
program is a chunk of --updates updates (`jaxuav.host.compiled.Chunk`, as training runs them).

    git clone https://github.com/FLAIROx/JaxMARL
    python benchmarks/jaxmarl_side_by_side.py --script JaxMARL/baselines/MAPPO/mappo_rnn_mpe.py
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import time
import types

HERE = os.path.dirname(os.path.abspath(__file__))


def _stand_ins() -> None:
    """No-op modules for JaxMARL's CLI and logging imports, where they are not installed."""
    for name, attrs in {"hydra": {"main": lambda **_: (lambda f: f)},
                        "omegaconf": {"OmegaConf": types.SimpleNamespace()},
                        "wandb": {"log": lambda *a, **k: None, "init": lambda *a, **k: None}
                        }.items():
        try:
            importlib.import_module(name)
        except ImportError:
            sys.modules[name] = types.SimpleNamespace(**attrs)


def _number(value):
    """YAML 1.1 (PyYAML) reads 2e-3 as a string; OmegaConf, which JaxMARL uses, as a float."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            pass
    return value


def time_jaxmarl(script: str, updates: int, repeats: int) -> dict:
    import jax
    import yaml

    _stand_ins()
    spec = importlib.util.spec_from_file_location("jaxmarl_mappo_rnn_mpe", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    config_file = os.path.join(os.path.dirname(script), "config", "mappo_homogenous_rnn_mpe.yaml")
    with open(config_file) as f:
        config = {k: _number(v) for k, v in yaml.safe_load(f).items()}
    steps_per_update = config["NUM_ENVS"] * config["NUM_STEPS"]
    config["TOTAL_TIMESTEPS"] = updates * steps_per_update
    train = jax.jit(module.make_train(config))
    key = jax.random.key_data(jax.random.PRNGKey(config["SEED"]))
    t0 = time.perf_counter()
    compiled = train.lower(key).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(key))  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(key))
        best = min(best, time.perf_counter() - t0)
    return {"side": "JaxMARL", "env": config["ENV_NAME"], "compile_s": compile_s,
            "run_s": best, "env_steps_per_s": updates * steps_per_update / best,
            "sizes": {k: config[k] for k in ("NUM_ENVS", "NUM_STEPS", "UPDATE_EPOCHS",
                                             "NUM_MINIBATCHES", "FC_DIM_SIZE",
                                             "GRU_HIDDEN_DIM")}}


def time_jaxuav(updates: int, repeats: int) -> dict:
    sys.path.insert(0, HERE)
    from train_throughput import BASE, JAXMARL_SIZES, measure

    r = measure(dict(BASE, **JAXMARL_SIZES, chunk_length=0), updates, repeats)
    return {"side": "jaxuav", "compile_s": r["compile_s"], "run_s": r["run_s"],
            "env_steps_per_s": r["env_steps_per_s"], "sizes": dict(JAXMARL_SIZES, num_envs=16)}


def run_side(side: str, args) -> dict:
    """Time one side in a fresh interpreter; returns its JSON line."""
    cmd = [sys.executable, os.path.abspath(__file__), "--side", side, "--script", args.script,
           "--updates", str(args.updates), "--repeats", str(args.repeats)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--script", required=True,
                    help="baselines/MAPPO/mappo_rnn_mpe.py of a JaxMARL checkout")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--updates", type=int, default=4, help="updates per timed run")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--side", choices=["jaxuav", "JaxMARL"], help=argparse.SUPPRESS)
    ap.add_argument("--out", default=os.path.join(HERE, "results", "jaxmarl_side_by_side.json"))
    args = ap.parse_args()
    if not os.path.isfile(args.script):
        sys.exit(f"--script: no file {args.script!r}; pass baselines/MAPPO/mappo_rnn_mpe.py "
                 "of a JaxMARL checkout")
    if args.side:  # a child: time one side, print one JSON line
        r = (time_jaxuav(args.updates, args.repeats) if args.side == "jaxuav"
             else time_jaxmarl(args.script, args.updates, args.repeats))
        print(json.dumps(r))
        return

    sys.path.insert(0, HERE)
    from common import write_results

    print(f"{'pair':>4} {'jaxuav steps/s':>15} {'JaxMARL steps/s':>16} {'ratio':>6}")
    pairs = []
    for i in range(args.pairs):
        order = ["jaxuav", "JaxMARL"] if i % 2 == 0 else ["JaxMARL", "jaxuav"]
        got = {side: run_side(side, args) for side in order}
        ratio = got["jaxuav"]["env_steps_per_s"] / got["JaxMARL"]["env_steps_per_s"]
        pairs.append({"order": order, **got, "ratio": ratio})
        print(f"{i:>4} {got['jaxuav']['env_steps_per_s']:>15,.0f} "
              f"{got['JaxMARL']['env_steps_per_s']:>16,.0f} {ratio:>6.2f}", flush=True)
    ratios = [p["ratio"] for p in pairs]
    print(f"ratio: median {statistics.median(ratios):.2f}, range {min(ratios):.2f}-"
          f"{max(ratios):.2f} over {len(ratios)} pairs")
    write_results(args.out, {"updates": args.updates, "repeats": args.repeats, "pairs": pairs})


if __name__ == "__main__":
    main()
