"""Run by test_devices.py in a process that sees 4 forced host devices
(XLA_FLAGS=--xla_force_host_platform_device_count=4): the same smoke runs laid over 1, 2 and
4 devices, checkpoints resumed on another count, and refused device counts. Writes what it
found to OUT/found.json. With --refusals only the refusals (seconds: nothing compiles).

    python tests/host/sharded_runs.py OUT [--refusals]
"""

import json
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1]))  # tests/, for conftest
from conftest import final_arrays, metric_rows  # noqa: E402
from jaxuav import config as jconfig  # noqa: E402
from jaxuav.host import session as runner  # noqa: E402
from jaxuav.devices import device_count  # noqa: E402

BASE = ["total_timesteps=2048", "updates_per_chunk=4", "checkpoint_every=4"]  # 8 updates


def train(run_dir: Path, *overrides: str, max_updates=None) -> None:
    config = jconfig.load("smoke", [*BASE, *overrides])
    assert runner.run(config, run_dir, progress=False, max_updates=max_updates) == 0


def gap(a: Path, b: Path) -> dict:
    """Largest differences between two finished runs: final float arrays, metric rows."""
    x, y = final_arrays(a, 8), final_arrays(b, 8)
    floats = [k for k in x if x[k].dtype.kind == "f"]
    rows = zip(metric_rows(a), metric_rows(b))
    return {"arrays": max(float(np.max(np.abs(x[k] - y[k]))) for k in floats),
            "metrics": max(abs(r[k] - s[k]) for r, s in rows for k in r
                           if isinstance(r[k], float)),
            "same_keys": sorted(x) == sorted(y)}


def refused(*overrides: str) -> str:
    try:
        runner.run(jconfig.load("smoke", [*BASE, *overrides]), OUT / "refused", progress=False)
    except jconfig.ConfigError as err:
        return str(err)
    return ""


OUT = Path(sys.argv[1])
found = {"devices": jax.local_device_count()}
found["refused_divisor"] = refused("devices=3")
found["refused_count"] = refused("devices=8")
found["auto"] = device_count(jconfig.load("smoke", ["devices=auto"]))
if "--refusals" not in sys.argv:
    train(OUT / "one", "devices=1")
    train(OUT / "four", "devices=4")
    found["four_vs_one"] = gap(OUT / "one", OUT / "four")
    # Saved on 4 devices, resumed on 1; saved on 1, resumed on 2.
    for first, then in ((4, 1), (1, 2)):
        run_dir = OUT / f"{first}-then-{then}"
        train(run_dir, f"devices={first}", max_updates=4)
        assert runner.run_training(None, [f"devices={then}"], resume=str(run_dir),
                                   progress=False) == 0
        found[f"{first}_then_{then}"] = gap(OUT / "one", run_dir)
        found[f"{first}_then_{then}_config"] = json.loads(
            (run_dir / "config.json").read_text())["devices"]
    # Seeds vmapped in one program, its envs over 2 devices.
    train(OUT / "seeds-one", "num_seeds=2", "seed_mode=vmap")
    train(OUT / "seeds-two", "num_seeds=2", "seed_mode=vmap", "devices=2")
    found["vmapped_seeds"] = gap(OUT / "seeds-one", OUT / "seeds-two")
(OUT / "found.json").write_text(json.dumps(found, indent=2))
