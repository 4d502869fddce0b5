"""The paper's experiments as resumable grids of cells: `python -m jaxuav.experiments NAME`.

Each experiment is a grid of cells (config x seed, or policy x scene); see `grid` for how
cells are kept, resumed and refused, and docs/EXPERIMENTS.md for the results.
"""

from jaxuav.experiments.ctde import CTDEvsIndependent
from jaxuav.experiments.planning_speed import PlanningSpeed
from jaxuav.experiments.rnn import RNNPlacement
from jaxuav.experiments.test_stage import TestStage
from jaxuav.experiments.trade_off import TradeOff, TradeOffProgressInTime

EXPERIMENTS = {e.name: e for e in (CTDEvsIndependent(), RNNPlacement(), TestStage(),
                                   PlanningSpeed(), TradeOff(),
                                   TradeOffProgressInTime())}

__all__ = ["EXPERIMENTS"]
