"""`python -m jaxuav.train`: train on a config (see `jaxuav.host.session` for the host loop,
`jaxuav.algorithms` for the learners, `jaxuav.registry` for the envs)."""

from __future__ import annotations

import argparse
import sys

from jaxuav.checkpoint import CheckpointError
from jaxuav.commands import non_negative_int, positive_int
from jaxuav.config import ConfigError
from jaxuav.devices import initialize
from jaxuav.host.session import run_training
from jaxuav.mappo.trainer import RunnerState, Trainer, make_train
from jaxuav.registry import make_env

__all__ = ["main", "make_train", "make_env", "Trainer", "RunnerState"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m jaxuav.train",
        description="Train MAPPO on a registered env (env.id=..., default the multi-UAV "
                    "world UAV-v0). With no arguments, trains the default config "
                    "(configs/default.toml's values) to completion.")
    ap.add_argument("--config", help="TOML config file (see configs/)")
    ap.add_argument("--out", help="run directory (default: runs/<time>)")
    ap.add_argument("--resume", metavar="RUN_DIR", help="continue a run from its checkpoint")
    ap.add_argument("--max-updates", type=non_negative_int, metavar="N",
                    help="stop (with a checkpoint) after N more updates; resume later")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--help-config", nargs="?", const="UAV-v0", metavar="ENV_ID",
                    help="list every config key (with the env keys of ENV_ID)")
    many = ap.add_argument_group(
        "several hosts", "One process per host (or per GPU), all started with the same "
        "arguments and a shared --out; the envs are split over every process's devices "
        "(devices=auto). Left out, the coordinator, process count and id come from the "
        "cluster's environment as JAX detects it (SLURM, Open MPI, ...).")
    many.add_argument("--distributed", action="store_true",
                      help="join a multi-process run (jax.distributed.initialize)")
    many.add_argument("--coordinator", metavar="HOST:PORT",
                      help="process 0's address, where every process meets")
    many.add_argument("--num-processes", type=positive_int, metavar="P",
                      help="processes in the run")
    many.add_argument("--process-id", type=non_negative_int, metavar="I",
                      help="this process, 0..P-1")
    many.add_argument("--coordinator-timeout", type=positive_int, default=120, metavar="S",
                      help="seconds to wait for every process to join (default 120)")
    ap.add_argument("overrides", nargs="*", help="key=value, e.g. lr=3e-4 env.num_uavs=8")
    args = ap.parse_intermixed_args(argv)
    if args.help_config:
        from jaxuav import registry
        from jaxuav.config import describe

        if args.help_config not in registry.ids():
            print(f"error: --help-config: {args.help_config!r} is not a registered env; "
                  f"choose one of {', '.join(registry.ids())}", file=sys.stderr)
            return 2
        print(describe(args.help_config))
        return 0
    try:
        if args.distributed or args.coordinator or args.num_processes or \
                args.process_id is not None:
            initialize(args.coordinator, args.num_processes, args.process_id,
                       args.coordinator_timeout)
        return run_training(args.config, args.overrides, out=args.out, resume=args.resume,
                            progress=not args.no_progress, max_updates=args.max_updates)
    except (ConfigError, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
