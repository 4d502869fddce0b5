"""`python -m jaxuav.train`: train MAPPO on a config (see `jaxuav.runner` for the host loop
and `jaxuav.mappo.trainer` for the pure training functions)."""

from __future__ import annotations

import argparse
import sys

from jaxuav.checkpoint import CheckpointError
from jaxuav.config import ConfigError
from jaxuav.mappo.trainer import RunnerState, Trainer, make_train
from jaxuav.registry import make_env
from jaxuav.runner import run_training

__all__ = ["main", "make_train", "make_env", "Trainer", "RunnerState"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m jaxuav.train",
        description="Train MAPPO on the multi-UAV environment. With no arguments, trains the "
                    "default config (configs/default.toml's values) to completion.")
    ap.add_argument("--config", help="TOML config file (see configs/)")
    ap.add_argument("--out", help="run directory (default: runs/<time>)")
    ap.add_argument("--resume", metavar="RUN_DIR", help="continue a run from its checkpoint")
    ap.add_argument("--max-updates", type=int, metavar="N",
                    help="stop (with a checkpoint) after N more updates; resume later")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--help-config", action="store_true", help="list every config key")
    ap.add_argument("overrides", nargs="*", help="key=value, e.g. lr=3e-4 env.num_uavs=8")
    args = ap.parse_intermixed_args(argv)
    if args.help_config:
        from jaxuav.config import describe
        print(describe())
        return 0
    try:
        return run_training(args.config, args.overrides, out=args.out, resume=args.resume,
                            progress=not args.no_progress, max_updates=args.max_updates)
    except (ConfigError, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
