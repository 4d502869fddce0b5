"""Training throughput against devices and against envs per device (config `devices`).

Each device count runs in its own process: on a machine with fewer accelerators than asked,
the devices are forced host (CPU) devices (`--xla_force_host_platform_device_count`), which
share the machine's cores, so there they measure the cost of the partitioned program, not a
speedup. The config is the default with num_envs = devices x envs per device and a short
rollout (--steps), timed like benchmarks/train_throughput.py (compile separate, best of
--repeats after a warm-up).

    python benchmarks/scaling.py [--devices 1 2 4] [--envs-per-device 16 256] [--steps 40]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import jax

from common import default_out, write_results  # benchmarks/common.py


def child(devices: int, envs: list[int], steps: int, updates: int, repeats: int) -> list[dict]:
    """Runs in the process that sees `devices` devices."""
    from train_throughput import measure

    rows = []
    for per_device in envs:
        case = {"num_envs": devices * per_device, "devices": devices, "num_steps": steps,
                "seed_mode": "sequential", "shield": "off"}
        r = measure(case, updates, repeats)
        r.update(envs_per_device=per_device, backend=jax.default_backend(),
                 visible_devices=jax.local_device_count())
        rows.append(r)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--envs-per-device", type=int, nargs="+", default=[16, 256])
    ap.add_argument("--steps", type=int, default=40,
                    help="rollout length per update (a multiple of chunk_length, 10)")
    ap.add_argument("--updates", type=int, default=2, help="updates per timed chunk")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=default_out(__file__, "scaling.json"))
    args = ap.parse_args()
    if args.child:
        rows = child(args.child, args.envs_per_device, args.steps, args.updates, args.repeats)
        print("ROWS " + json.dumps(rows))
        return
    print(f"{'devices':>7} {'envs/dev':>8} {'envs':>6} {'backend':>7} {'compile s':>9} "
          f"{'env-steps/s':>12}")
    rows = []
    for n in args.devices:
        env = dict(os.environ)
        if jax.local_device_count() < n:  # forced host devices, in the child only
            env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") +
                                f" --xla_force_host_platform_device_count={n}")
            env["JAX_PLATFORMS"] = "cpu"
        done = subprocess.run(
            [sys.executable, __file__, "--child", str(n), "--envs-per-device",
             *map(str, args.envs_per_device), "--steps", str(args.steps), "--updates",
             str(args.updates), "--repeats", str(args.repeats)],
            env=env, capture_output=True, text=True, check=False)
        line = [x for x in done.stdout.splitlines() if x.startswith("ROWS ")]
        if done.returncode or not line:
            sys.exit(f"{n} devices failed:\n{done.stderr[-3000:]}")
        for r in json.loads(line[0][5:]):
            rows.append(r)
            print(f"{n:>7} {r['envs_per_device']:>8} {r['num_envs']:>6} {r['backend']:>7} "
                  f"{r['compile_s']:>9.1f} {r['env_steps_per_s']:>12,.0f}", flush=True)
    write_results(args.out, {"steps": args.steps, "updates_per_chunk": args.updates,
                             "results": rows})


if __name__ == "__main__":
    main()
