"""What every experiment shares: its settings (full or quick), the base config, its cells."""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from pathlib import Path

from jaxuav import config as jconfig
from jaxuav.experiments.cells import train_cell
from jaxuav.experiments.grid import Cell, Store

VERSION = 1  # of the cells' specs and results; bump when a change makes old cells invalid

# Full size: 1M env steps per cell (the default run's curves flatten by 0.5-1M; one check cell
# per experiment trains 2M), 1,000 evaluation episodes, teams of 2, 4, 6 and 8 UAVs where an
# experiment varies the team. Quick: the smoke config, 2 seeds, teams of 2 and 4 (every table,
# figure and code path, at half the programs to compile).
FULL = {"base": None, "steps": 1_000_000, "episodes": 1000, "seeds": None,
        "counts": (2, 4, 6, 8)}
QUICK = {"base": "smoke", "steps": 2048, "episodes": 16, "seeds": 2, "counts": (2, 4)}
# Checkpoint every 25 updates (one chunk): a killed cell loses at most one chunk.
COMMON = ["checkpoint_every=25", "updates_per_chunk=25"]
# Quick: a cell's 8 updates in one chunk and one checkpoint; a constant lr, so a cell trained
# for twice the steps (the check) is the same program.
QUICK_COMMON = ["checkpoint_every=8", "updates_per_chunk=8", "anneal_lr=false"]


@dataclass
class Context:
    """The settings of one invocation. seeds: --seeds K (None: each experiment's own
    minimum); store: the results folder."""

    quick: bool
    seeds: int | None
    store: Store
    report_dir: Path
    _memo: dict = field(default_factory=dict, repr=False)  # cells and configs, made once

    @property
    def size(self) -> dict:
        return QUICK if self.quick else FULL

    @property
    def episodes(self) -> int:
        return self.size["episodes"]

    @property
    def steps(self) -> int:
        return self.size["steps"]

    @property
    def counts(self) -> tuple[int, ...]:
        """The team sizes of the experiments that vary the number of UAVs."""
        return self.size["counts"]

    def base(self) -> jconfig.Config:
        """The config every cell overrides: default (or smoke) at `steps` env steps."""
        if "base" not in self._memo:
            common = QUICK_COMMON if self.quick else COMMON
            self._memo["base"] = jconfig.load(self.size["base"],
                                              [*common, f"total_timesteps={self.steps}"])
        return self._memo["base"]

    def num_seeds(self, minimum: int) -> int:
        return self.seeds or (self.size["seeds"] or minimum)

    def train(self, overrides: list[str], seed: int) -> Cell:
        key = ("train", tuple(overrides), seed)
        if key not in self._memo:
            self._memo[key] = train_cell(self.base(), overrides, seed, self.episodes)
        return self._memo[key]

    def pso_config(self, num_uavs: int):
        """The particle-swarm planner's settings for a team of num_uavs (a smaller swarm with
        --quick), its swarm scaled with the team (`PSOConfig.for_team`)."""
        from jaxuav.baselines.pso import PSOConfig

        if self.quick:
            return PSOConfig(num_particles=8, iterations=2, horizon=8, knots=2,
                             replan_every=4).for_team(num_uavs)
        return PSOConfig().for_team(num_uavs)

    def settings(self) -> dict:
        """What a results folder must agree on (--seeds may grow between invocations)."""
        return {"version": VERSION, "quick": self.quick, "steps": self.steps,
                "episodes": self.episodes, "base": self.base().to_dict()}


class Experiment(abc.ABC):
    """An experiment: a name, its cells (which may depend on finished ones) and its report."""

    name = ""
    about = ""

    @abc.abstractmethod
    def cells(self, ctx: Context, records: dict[str, dict]) -> list[Cell]:
        """The cells to run, given the finished records so far."""

    @abc.abstractmethod
    def report(self, ctx: Context, records: dict[str, dict]) -> tuple[str, dict]:
        """(Markdown, JSON-native dict) of the finished cells; writes figures to
        ctx.report_dir and names missing cells."""


def results_of(records: dict[str, dict], cells: list[Cell]) -> list[dict]:
    """The results of the finished ones among `cells`, in order."""
    return [records[c.name]["result"] for c in cells if c.name in records]


def missing(records: dict[str, dict], cells: list[Cell]) -> list[str]:
    return [c.name for c in cells if c.name not in records]
