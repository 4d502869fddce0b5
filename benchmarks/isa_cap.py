"""The same programs natively and under XLA's AVX2 cap, side by side.

A speed trick tuned on one CPU can lose on another. On a host with AVX-512, XLA's
`--xla_cpu_max_isa=AVX2` compiles for AVX2 only, so one machine gives both figures in one
window. Each case runs in a fresh interpreter (XLA reads its flags once, at start), natively
and capped in ABBA order over --pairs pairs; the figure that means something is the ratio
within a pair (capped rate / native rate), not either rate alone.

Cases (`--cases`): `default` (the default config's training chunk), `jaxmarl` (JaxMARL
MAPPO-RNN's sizes, whole-rollout BPTT, as `train_throughput.py` times them), `env-16x4` and
`env-4096x4` (the env through auto-reset, as `env_throughput.py` times it).

    python benchmarks/isa_cap.py [--pairs 2] [--cases default jaxmarl env-16x4 env-4096x4]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

from common import cpu, default_out, write_results  # benchmarks/common.py

CAP = "--xla_cpu_max_isa=AVX2"
CASES = ("default", "jaxmarl", "env-16x4", "env-4096x4")


def measure_case(name: str) -> dict:
    """One case's rate in this interpreter: env steps/s (training) or UAV-steps/s (env)."""
    if name.startswith("env-"):
        from env_throughput import measure

        envs, uavs = (int(n) for n in name[4:].split("x"))
        r = measure(envs, uavs, max(10, min(200, 1_000_000 // envs)))
        return {"rate": r["uav_steps_per_s"], "unit": "UAV-steps/s", "compile_s": r["compile_s"]}
    from train_throughput import BASE, JAXMARL_SIZES, measure

    case = dict(BASE) if name == "default" else dict(BASE, **JAXMARL_SIZES, chunk_length=0)
    r = measure(case, 2, 2)
    return {"rate": r["env_steps_per_s"], "unit": "env-steps/s", "compile_s": r["compile_s"]}


def run_child(name: str, capped: bool) -> dict:
    flags = os.environ.get("XLA_FLAGS", "").replace(CAP, "").strip()
    env = dict(os.environ, XLA_FLAGS=f"{flags} {CAP}".strip() if capped else flags)
    out = subprocess.run([sys.executable, os.path.abspath(__file__), "--child", name],
                         check=True, capture_output=True, text=True, env=env).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", choices=CASES, default=list(CASES))
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--child", choices=CASES, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=default_out(__file__, "isa_cap.json"))
    args = ap.parse_args()
    if args.child:  # one case, one JSON line
        print(json.dumps(measure_case(args.child)))
        return
    if cpu()["simd"] != "avx512f":
        print(f"note: this CPU's widest extension is {cpu()['simd']}, so the AVX2 cap changes "
              "little or nothing here")
    print(f"{'case':<11} {'pair':>4} {'native':>11} {'AVX2 cap':>11} {'cap/native':>10}  unit")
    rows = []
    for name in args.cases:
        for i in range(args.pairs):
            order = [False, True] if i % 2 == 0 else [True, False]
            got = {capped: run_child(name, capped) for capped in order}
            ratio = got[True]["rate"] / got[False]["rate"]
            rows.append({"case": name, "pair": i, "native": got[False], "avx2_cap": got[True],
                         "cap_over_native": ratio})
            print(f"{name:<11} {i:>4} {got[False]['rate']:>11,.0f} {got[True]['rate']:>11,.0f} "
                  f"{ratio:>10.2f}  {got[False]['unit']}", flush=True)
        ratios = [r["cap_over_native"] for r in rows if r["case"] == name]
        print(f"{name:<11} median cap/native {statistics.median(ratios):.2f}", flush=True)
    write_results(args.out, {"cap": CAP, "pairs": args.pairs, "results": rows})


if __name__ == "__main__":
    main()
