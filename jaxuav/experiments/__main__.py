"""`python -m jaxuav.experiments NAME [--quick] [--seeds K] [--out DIR] [--report]`.

Runs (or completes) an experiment's grid of cells, then writes its tables (results.md,
results.json) and figures to --report-dir (default OUT/NAME/). Stop it at any time: a rerun
skips the finished cells and resumes an interrupted one from its checkpoint. --report writes
the tables of the cells that exist, without running any.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from jaxuav import rundir
from jaxuav.commands import non_negative_float, positive_float, positive_int
from jaxuav.config import ConfigError
from jaxuav.experiments import EXPERIMENTS
from jaxuav.experiments.cells import CellFailed, current_spec
from jaxuav.experiments.experiment import Context
from jaxuav.experiments.grid import GridError, Store, read_finished, run_all


def parse(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m jaxuav.experiments",
                                 description=__doc__.split("\n")[0],
                                 epilog="experiments: " + "; ".join(
                                     f"{k}: {e.about}" for k, e in EXPERIMENTS.items()))
    ap.add_argument("name", help="the experiment (or 'all')")
    ap.add_argument("--quick", action="store_true",
                    help="tiny runs (the smoke config), 2 seeds: minutes, same code path")
    ap.add_argument("--seeds", type=positive_int, help="seeds per config (default: each experiment's "
                                              "minimum; 2 with --quick)")
    ap.add_argument("--out", help="results folder (default runs/experiments, or "
                                  "runs/experiments-quick with --quick)")
    ap.add_argument("--report-dir", help="where tables and figures go: DIR/NAME/ (default "
                                         "OUT/NAME/)")
    ap.add_argument("--report", action="store_true", help="only write the tables and figures "
                                                          "of the cells that exist")
    ap.add_argument("--ray", metavar="ADDRESS",
                    help="run the cells as tasks on a Ray cluster: 'local' (start one here), "
                         "'auto' (the one `ray start` runs here) or HOST:PORT; --out must be "
                         "on storage every node sees (needs the ray extra)")
    ap.add_argument("--ray-timeout", type=positive_float, default=30.0, metavar="S",
                    help="seconds to wait for the Ray cluster at ADDRESS to answer (default 30)")
    ap.add_argument("--cell-cpus", type=positive_float, default=1.0, metavar="N",
                    help="CPUs each cell's task asks of Ray (default 1)")
    ap.add_argument("--cell-gpus", type=non_negative_float, default=0.0, metavar="N",
                    help="GPUs each cell's task asks of Ray (default 0)")
    args = ap.parse_args(argv)
    known = [*EXPERIMENTS, "all"]
    if args.name not in known:
        ap.error(f"unknown experiment {args.name!r}; known: {', '.join(known)}")
    if args.seeds is not None and args.seeds < 1:
        ap.error(f"--seeds: at least 1, got {args.seeds}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    out = Path(args.out or ("runs/experiments-quick" if args.quick else "runs/experiments"))
    store = Store(out, current_spec)
    names = list(EXPERIMENTS) if args.name == "all" else [args.name]
    _cache(out)
    pool = None
    try:
        if args.ray and not args.report:
            from jaxuav.experiments.cluster import RayCells
            pool = RayCells(args.ray, args.cell_cpus, args.cell_gpus, args.ray_timeout)
        for name in names:
            code = _experiment(name, args, out, store, pool)
            if code:
                return code
    except (GridError, ConfigError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    finally:
        if pool is not None:
            pool.close()
    return 0


def _experiment(name: str, args: argparse.Namespace, out: Path, store: Store, pool) -> int:
    """Run (or only report) one experiment; the exit code."""
    exp = EXPERIMENTS[name]
    report_dir = Path(args.report_dir or out) / name
    report_dir.mkdir(parents=True, exist_ok=True)
    ctx = Context(args.quick, args.seeds, store, report_dir)
    t0 = time.perf_counter()
    try:
        store.check_manifest(name, ctx.settings())
        if args.report:
            records = read_finished(store, lambda rec, e=exp, c=ctx: e.cells(c, rec))
        else:
            print(f"{name}: {exp.about}; results in {out}", flush=True)
            records = run_all(store, lambda rec, e=exp, c=ctx: e.cells(c, rec), pool=pool)
    except (GridError, CellFailed, ConfigError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    md, data = exp.report(ctx, records)
    data = {"experiment": name, "about": exp.about, "settings": ctx.settings(),
            "cells": {k: {"wall_s": r["wall_s"], "host": r["host"], "jax": r.get("jax")}
                      for k, r in records.items()},
            "cpu_s": sum(r["wall_s"] for r in records.values()), **data}
    title = f"# {name}\n\n{exp.about}. {'Quick size. ' if args.quick else ''}"
    (report_dir / "results.md").write_text(f"{title}\n\n{md}\n")
    rundir.write_json(report_dir / "results.json", json.loads(json.dumps(data)))
    print(md)
    print(f"{name}: wrote {report_dir / 'results.md'} and results.json "
          f"({time.perf_counter() - t0:.0f} s)")
    return 0


def _cache(out: Path) -> None:
    """A persistent XLA cache in the results folder: the seeds of one config (and a rerun)
    reuse the compiled programs instead of compiling them again."""
    import jax

    if not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", str(out / ".xla_cache"))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


if __name__ == "__main__":
    sys.exit(main())
