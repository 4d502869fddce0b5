"""One episode of the reference controller, drawn to a PNG.

    python -m jaxuav.demo [--num-uavs 4] [--seed 0] [--out demo.png]
"""

from __future__ import annotations

import argparse
import sys

import jax
import numpy as np

from jaxuav.baselines import reference_policy
from jaxuav.commands import non_negative_int, positive_int
from jaxuav.envs.uav import UAVEnv
from jaxuav.envs.uav.viewer import plot_episode
from jaxuav.evaluation import rollout_episode


def run(num_uavs: int = 4, seed: int = 0, out: str = "demo.png") -> str:
    """Roll out one episode, save the figure to out, and return the one-line summary."""
    env = UAVEnv(num_uavs=num_uavs)
    params = env.default_params
    traj, state = rollout_episode(env, reference_policy(env, params), jax.random.key(seed),
                                  params)
    arrived, crashed = int(np.sum(state.arrived)), int(np.sum(state.crashed))
    coverage, ret = float(np.mean(state.covered)), float(np.sum(traj["reward"]))
    summary = (f"reference controller, {num_uavs} UAVs, seed {seed}: {arrived}/{num_uavs} arrived, "
               f"{crashed} crashed, coverage {coverage:.1%}, return {ret:.3f}, "
               f"{len(traj['reward'])} steps")
    plot_episode(traj, state, params, out, title=summary)
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m jaxuav.demo",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--num-uavs", type=positive_int, default=4)
    ap.add_argument("--seed", type=non_negative_int, default=0)
    ap.add_argument("--out", default="demo.png", help="PNG file to write")
    args = ap.parse_args(argv)
    print(run(args.num_uavs, args.seed, args.out))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
