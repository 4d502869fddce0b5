"""jaxuav against JaxMARL's baselines at identical sizes, timed in alternation, and their
learning curves on equal env steps.

JaxMARL's own training script (a JaxMARL checkout's `baselines/MAPPO/mappo_rnn_mpe.py`, or
`baselines/IPPO/ippo_ff_mpe.py` for the feed-forward case, each with its config file's
defaults) against jaxuav at the same sizes: 16 envs, 128-step rollouts, 4 epochs x 4
minibatches; MAPPO-RNN: FC and GRU of 128, a centralised critic, whole-rollout BPTT as
JaxMARL trains; IPPO-FF: no RNN, two layers of 64 (rnn_size 0), a critic per agent on its own
observation.
--env mpe runs jaxuav's trainer on JaxMARL's own MPE simple_spread with its 5 discrete moves
(3 agents, through `from_jaxmarl`, registry id MPE-simple-spread-discrete-v3), as JaxMARL's
scripts train it: the same env and the same action head (a categorical over the moves), so
only the trainers differ. Its 26-step limit is a termination, as JaxMARL's GAE treats it, and
the networks are JaxMARL's: ReLU and a gradient clip per network for MAPPO-RNN (its
ACTIVATION setting is unused there), one tanh network clipped as a whole for IPPO-FF.
--env mpe-continuous runs it with continuous actions instead
(MPE-simple-spread-v3, a Gaussian over the env's 5-vector, the same physics; JaxMARL's side
stays discrete), --env uav on jaxuav's own UAV env with 3 UAVs.

Each side runs in a fresh interpreter, one after the other, in ABBA order over --pairs pairs.
This machine's speed drifts by tens of percent over minutes, so the figure that means
something is the ratio within a pair, not either rate alone. Each side compiles its training
program (timed apart), runs it once to warm up, then times it (best of --repeats). For
JaxMARL the program is its whole `train`: network init, env reset and --updates updates in its
lax.scan, with its per-update logging callback. Its command-line and logging libraries
(hydra, omegaconf, wandb) are replaced by no-op stand-ins when they are not installed: they
only parse its config and log, and its config disables wandb. For jaxuav the program is a
chunk of --updates updates (`jaxuav.host.compiled.Chunk`, as training runs them).

--curves STEPS trains each side for STEPS env steps (--seeds seeds each, both with the JaxMARL
config's learning rate, entropy coefficient and annealing) and records the mean episode return
per update: JaxMARL's as its own logging callback computes it (caught instead of sent to
wandb; divided by the number of agents, which its log wrapper multiplies it by), jaxuav's from
its metrics (the team reward, the mean of the agents' rewards, which simple_spread's agents
share but for their own collisions).

    git clone https://github.com/FLAIROx/JaxMARL
    python benchmarks/jaxmarl_side_by_side.py --script JaxMARL/baselines/MAPPO/mappo_rnn_mpe.py
    python benchmarks/jaxmarl_side_by_side.py --script JaxMARL/baselines/MAPPO/mappo_rnn_mpe.py \
        --env mpe
    python benchmarks/jaxmarl_side_by_side.py --script JaxMARL/baselines/IPPO/ippo_ff_mpe.py \
        --env mpe
    python benchmarks/jaxmarl_side_by_side.py --script ... --env mpe --curves 500000 --seeds 2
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


# JaxMARL's scripts: their config file and whether they train an RNN.
SCRIPTS = {"mappo_rnn_mpe.py": ("mappo_homogenous_rnn_mpe.yaml", True),
           "ippo_ff_mpe.py": ("ippo_ff_mpe.yaml", False)}
MPE = {"mpe": "MPE-simple-spread-discrete-v3", "mpe-continuous": "MPE-simple-spread-v3"}


def _jaxmarl(script: str):
    """(JaxMARL's script as a module, its config dict)."""
    import yaml

    _stand_ins()
    spec = importlib.util.spec_from_file_location("jaxmarl_baseline", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    config_name, _ = SCRIPTS[os.path.basename(script)]
    with open(os.path.join(os.path.dirname(script), "config", config_name)) as f:
        config = {k: _number(v) for k, v in yaml.safe_load(f).items()}
    return module, config


def time_jaxmarl(script: str, updates: int, repeats: int) -> dict:
    import jax

    module, config = _jaxmarl(script)
    steps_per_update = config["NUM_ENVS"] * config["NUM_STEPS"]
    config["TOTAL_TIMESTEPS"] = updates * steps_per_update
    sys.path.insert(0, HERE)
    from common import compile_and_time

    compile_s, best = compile_and_time(jax.jit(module.make_train(config)), (
        jax.random.key_data(jax.random.PRNGKey(config["SEED"])),), repeats)
    return {"side": "JaxMARL", "env": config["ENV_NAME"], "compile_s": compile_s,
            "run_s": best, "env_steps_per_s": updates * steps_per_update / best,
            "sizes": {k: config.get(k) for k in ("NUM_ENVS", "NUM_STEPS", "UPDATE_EPOCHS",
                                                 "NUM_MINIBATCHES", "FC_DIM_SIZE",
                                                 "GRU_HIDDEN_DIM")}}


def jaxuav_case(env: str, recurrent: bool, jaxmarl_config: dict | None = None) -> dict:
    """jaxuav's config overrides at the sizes of JaxMARL's script (see the module docstring);
    with jaxmarl_config, also its learning rate, entropy coefficient and annealing."""
    sys.path.insert(0, HERE)
    from train_throughput import BASE, JAXMARL_SIZES

    if recurrent:
        case = dict(BASE, **JAXMARL_SIZES, chunk_length=0)
    else:
        case = dict(BASE, **dict(JAXMARL_SIZES, rnn="none", critic="local", fc_size=64,
                                 rnn_size=0), chunk_length=0)
    if env in MPE:
        # JaxMARL's scripts treat MPE's step limit as terminal (their GAE bootstraps past no
        # done); its MAPPO-RNN networks are ReLU whatever its config's ACTIVATION says, with
        # an optimizer (and a gradient clip) per network; its IPPO-FF is one tanh network.
        case.pop("env.num_uavs")
        case.update({"env.id": MPE[env], "env.time_limit": "terminate",
                     "activation": "relu" if recurrent else "tanh",
                     "grad_clip": "separate" if recurrent else "joint"})
    if jaxmarl_config:
        case.update(lr=jaxmarl_config["LR"], ent_coef=jaxmarl_config["ENT_COEF"],
                    anneal_lr=str(bool(jaxmarl_config["ANNEAL_LR"])).lower())
    return case


def time_jaxuav(env: str, recurrent: bool, updates: int, repeats: int) -> dict:
    sys.path.insert(0, HERE)
    from train_throughput import measure

    case = jaxuav_case(env, recurrent)
    r = measure(case, updates, repeats)
    return {"side": "jaxuav", "env": case.get("env.id", "UAV-v0"), "compile_s": r["compile_s"],
            "run_s": r["run_s"], "env_steps_per_s": r["env_steps_per_s"], "sizes": case}


def curve_jaxmarl(script: str, steps: int, seed: int) -> dict:
    """JaxMARL's script trained for `steps` env steps: its logged return per update."""
    import jax

    import jaxmarl

    module, config = _jaxmarl(script)
    rows = []
    key_name = "returns" if SCRIPTS[os.path.basename(script)][1] else \
        "returned_episode_returns"
    # Its MPELogWrapper logs every agent's return times the number of agents ("to match the
    # on-policy codebase"); divided back, it is one agent's return, as jaxuav's.
    agents = jaxmarl.make(config["ENV_NAME"], **config["ENV_KWARGS"]).num_agents
    module.wandb = types.SimpleNamespace(  # its logging callback, caught
        log=lambda m: rows.append(float(m[key_name]) / agents), init=lambda *a, **k: None)
    config["TOTAL_TIMESTEPS"] = steps
    t0 = time.perf_counter()
    jax.block_until_ready(jax.jit(module.make_train(config))(
        jax.random.key_data(jax.random.PRNGKey(seed))))
    per_update = config["NUM_ENVS"] * config["NUM_STEPS"]
    return {"side": "JaxMARL", "seed": seed, "wall_s": time.perf_counter() - t0,
            "env_steps": [per_update * (i + 1) for i in range(len(rows))], "return": rows}


def curve_jaxuav(script: str, env: str, steps: int, seed: int) -> dict:
    """jaxuav at the same sizes and learning settings trained for `steps` env steps: the
    mean return of the episodes that ended in each update."""
    import jax
    import numpy as np

    from jaxuav.config import load
    from jaxuav.mappo.trainer import make_train

    _, jaxmarl_config = _jaxmarl(script)
    case = jaxuav_case(env, SCRIPTS[os.path.basename(script)][1], jaxmarl_config)
    config = load(None, [f"{k}={v}" for k, v in case.items()] + [f"total_timesteps={steps}"])
    t0 = time.perf_counter()
    _, metrics = jax.jit(make_train(config))(jax.random.key(seed))
    returns = np.asarray(metrics["return"]).tolist()
    return {"side": "jaxuav", "seed": seed, "wall_s": time.perf_counter() - t0,
            "env_steps": [config.env_steps_per_update * (i + 1) for i in range(len(returns))],
            "return": returns}


def run_side(side: str, args, seed: int | None = None) -> dict:
    """Time (or, with --curves, train) one side in a fresh interpreter; its JSON line."""
    cmd = [sys.executable, os.path.abspath(__file__), "--side", side, "--script", args.script,
           "--env", args.env, "--updates", str(args.updates), "--repeats", str(args.repeats)]
    if args.curves:
        cmd += ["--curves", str(args.curves), "--seed", str(seed)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def child(args) -> dict:
    recurrent = SCRIPTS[os.path.basename(args.script)][1]
    if args.curves:
        return (curve_jaxuav(args.script, args.env, args.curves, args.seed)
                if args.side == "jaxuav" else curve_jaxmarl(args.script, args.curves, args.seed))
    return (time_jaxuav(args.env, recurrent, args.updates, args.repeats)
            if args.side == "jaxuav" else time_jaxmarl(args.script, args.updates, args.repeats))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--script", required=True,
                    help="baselines/MAPPO/mappo_rnn_mpe.py or baselines/IPPO/ippo_ff_mpe.py of "
                         "a JaxMARL checkout")
    ap.add_argument("--env", choices=["uav", *MPE], default="uav",
                    help="jaxuav's side: its UAV env (3 UAVs) or JaxMARL's MPE simple_spread "
                         "(discrete moves, as JaxMARL's side, or continuous actions)")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--updates", type=int, default=4, help="updates per timed run")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--curves", type=int, metavar="STEPS",
                    help="train each side STEPS env steps and record its return per update")
    ap.add_argument("--seeds", type=int, default=2, help="seeds per side with --curves")
    ap.add_argument("--seed", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--side", choices=["jaxuav", "JaxMARL"], help=argparse.SUPPRESS)
    ap.add_argument("--out", help="JSON file (default: results/jaxmarl_side_by_side[_<case>]"
                                  ".json)")
    args = ap.parse_args()
    if not os.path.isfile(args.script) or os.path.basename(args.script) not in SCRIPTS:
        sys.exit(f"--script: {args.script!r} is not one of {', '.join(SCRIPTS)} in a JaxMARL "
                 "checkout")
    if args.side:  # a child: one side, one JSON line
        print(json.dumps(child(args)))
        return

    sys.path.insert(0, HERE)
    from common import write_results

    case = os.path.basename(args.script)[:-3] + ("" if args.env == "uav" else
                                           f"_on_{args.env.replace('-', '_')}")
    tag = "" if case == "mappo_rnn_mpe" else f"_{case}"
    out = args.out or os.path.join(HERE, "results", f"jaxmarl_side_by_side{tag}"
                                   f"{'_curves' if args.curves else ''}.json")
    if args.curves:
        write_results(out, {"case": case, "steps": args.curves, "runs": curves(args)})
        return
    print(f"{case}\n{'pair':>4} {'jaxuav steps/s':>15} {'JaxMARL steps/s':>16} {'ratio':>6}")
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
    write_results(out, {"case": case, "updates": args.updates, "repeats": args.repeats,
                        "pairs": pairs})


def curves(args) -> list[dict]:
    """Each side's learning curve per seed (alternating sides), and a table of the mean return
    over the last tenth of the env steps."""
    runs = []
    for seed in range(args.seeds):
        for side in (["jaxuav", "JaxMARL"] if seed % 2 == 0 else ["JaxMARL", "jaxuav"]):
            runs.append(run_side(side, args, seed))
            r = runs[-1]
            tail = r["return"][-max(1, len(r["return"]) // 10):]
            print(f"{side:>8} seed {seed}: {r['env_steps'][-1]:,} env steps in "
                  f"{r['wall_s']:.0f} s, return over the last tenth "
                  f"{statistics.mean(tail):+.2f}", flush=True)
    return runs


if __name__ == "__main__":
    main()
