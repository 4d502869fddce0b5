"""Policy latency: wall-clock time of one decision of the jitted actor (`jaxuav.Policy.act`).

Freshly initialised actor parameters (nothing is trained: the latency does not depend on the
weights' values) with the default config (`jaxuav.config.load()`). One call acts for one UAV
(obs (1, obs_size)) or for the whole group (obs (N, obs_size)); each call is timed on its own,
including `jax.block_until_ready`, after a warm-up, and the median and p99 over the calls are
reported, without and with the safety filter (`jaxuav.envs.uav.safety`, applied by `Policy.act`
with shielded=True: one more jitted call per decision). The same actor exported
(`jaxuav.export`: `jax.export`, and ONNX run by onnxruntime where the deploy extra is
installed) is timed for one UAV's decision, mean action, without and with the filter, from
numpy inputs to numpy outputs (as an onboard program calls it).

    python benchmarks/policy_latency.py [--calls 2000] [--group 4] [--policy PATH]

`--policy` times a saved policy instead (a run directory or policy file, e.g. an experiment
cell's, a composition of policies trained apart included), flown at its run's ω.
"""

from __future__ import annotations

import argparse
import importlib.util
import tempfile
from pathlib import Path

import jax
import numpy as np
import jax.numpy as jnp

from jaxuav.algorithms import make_algorithm
from jaxuav.config import load
from jaxuav.export import export_policy, run_exported
from jaxuav.experiments.planning_speed import time_calls
from jaxuav.mappo.agent import make_agent
from jaxuav.policy import Policy
from jaxuav.registry import make_env
from common import default_out, write_results  # benchmarks/common.py


def measure(policy: Policy, obs_size: int, num_uavs: int, deterministic: bool, calls: int,
            shielded: bool = False, warmup: int = 50) -> dict:
    obs = jax.random.normal(jax.random.key(1), (num_uavs, obs_size))
    hidden = policy.init_hidden(num_uavs)
    starts = jnp.zeros(num_uavs, bool)
    key = jax.random.key(2)

    def act():
        return policy.act(obs, hidden, starts, key=key, deterministic=deterministic,
                          shielded=shielded)

    return {"num_uavs": num_uavs, "deterministic": deterministic, "shielded": shielded,
            **time_calls(act, calls, warmup)}


def measure_exported(policy: Policy, fmt: str, shielded: bool, obs_size: int, calls: int,
                     tmp: Path, warmup: int = 50) -> dict:
    """One UAV's decision through the exported file (`jaxuav.export.run_exported`)."""
    path = tmp / f"policy-{fmt}-{shielded}"
    meta = export_policy(policy, fmt, path, shielded=shielded)
    decide = run_exported(fmt, path.read_bytes())
    obs = np.asarray(jax.random.normal(jax.random.key(1), (1, obs_size)), np.float32)
    hidden = [np.zeros((1, h), np.float32) for h in meta["hidden"]["sizes"]]
    starts = np.zeros(1, bool)
    return {"format": fmt, "num_uavs": 1, "deterministic": True, "shielded": shielded,
            "file_bytes": path.stat().st_size,
            **time_calls(lambda: decide(obs, starts, *hidden), calls, warmup)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--group", type=int, default=4, help="UAVs in the whole-group case")
    ap.add_argument("--policy", help="a saved policy to time instead of a fresh default actor")
    ap.add_argument("--out", default=default_out(__file__, "policy_latency.json"))
    args = ap.parse_args()
    policy = fresh_policy() if args.policy is None else Policy.open(args.policy)
    config, obs_size = policy.config, policy.spec.obs_size
    print(f"actor: rnn={config.rnn} cell={config.cell} fc_size={config.fc_size} "
          f"rnn_size={config.rnn_size}, conditioning={policy.spec.conditioning}, "
          f"obs_size={obs_size}; {args.calls} calls each")
    print(f"{'UAVs':>4} {'action':>8} {'filter':>6} {'first call s':>12} {'median us':>10} "
          f"{'p99 us':>9}")
    rows = []
    for num_uavs in (1, args.group):
        for deterministic, shielded in ((True, False), (False, False), (True, True)):
            r = measure(policy, obs_size, num_uavs, deterministic, args.calls, shielded)
            rows.append(r)
            print(f"{num_uavs:>4} {'mean' if deterministic else 'sampled':>8} "
                  f"{'on' if shielded else 'off':>6} {r['first_call_s']:>12.2f} "
                  f"{r['median_us']:>10.0f} {r['p99_us']:>9.0f}", flush=True)
    exported = []
    formats = ["jax"] + (["onnx"] if all(importlib.util.find_spec(m)
                                         for m in ("jax2onnx", "onnxruntime")) else [])
    print(f"\nexported, one UAV, mean action ({', '.join(formats)}; numpy in, numpy out)")
    print(f"{'format':>6} {'filter':>6} {'median us':>10} {'p99 us':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for fmt in formats:
            for shielded in (False, True):
                r = measure_exported(policy, fmt, shielded, obs_size, args.calls, Path(tmp))
                exported.append(r)
                print(f"{fmt:>6} {'on' if shielded else 'off':>6} {r['median_us']:>10.0f} "
                      f"{r['p99_us']:>9.0f}", flush=True)
    write_results(args.out, {"policy": args.policy,
                             "config": {"rnn": config.rnn, "cell": config.cell,
                                        "fc_size": config.fc_size, "rnn_size": config.rnn_size,
                                        "conditioning": policy.spec.conditioning,
                                        "obs_size": obs_size}, "results": rows,
                             "exported": exported})


def fresh_policy() -> Policy:
    """The default config's actor with freshly drawn parameters."""
    config = load()
    env = make_env(config)
    agent = make_agent(config.network, env.num_agents, env.action_size, env.obs_size,
                       env.global_state_size)
    h = agent.init_hidden(1)[0]
    actor_params = agent.actor.init(jax.random.key(0), tuple(x[:1] for x in h),
                                    jnp.zeros((1, 1, env.obs_size)), jnp.zeros((1, 1), bool))
    return Policy(config, make_algorithm(config).actor_spec(), actor_params)


if __name__ == "__main__":
    main()
