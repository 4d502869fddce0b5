"""The committed records stay readable by this version: experiment cells (their specs and
names), their policy files (written before actor specs), and the reports made from them."""

from pathlib import Path

import jax
import numpy as np
import pytest

from jaxuav.experiments.__main__ import main as experiments
from jaxuav.policy import Policy
from jaxuav.registry import make

ROOT = Path(__file__).resolve().parents[2]
CELLS = ROOT / "benchmarks" / "results" / "experiments"


@pytest.mark.parametrize("name", ["rnn-placement", "ctde-vs-independent", "test-stage",
                                  "planning-speed", "trade-off", "trade-off-progress-in-time"])
def test_committed_cells_give_the_committed_report(tmp_path, name):
    """Every cell is found under its committed name with a matching spec (no cell is
    missing or refused), and the report made from them is the committed one, byte for byte."""
    assert experiments([name, "--report", "--out", str(CELLS), "--report-dir",
                        str(tmp_path)]) == 0
    made = (tmp_path / name / "results.md").read_text()
    assert made == (ROOT / "docs" / "experiments" / name / "results.md").read_text()


def test_a_committed_policy_file_flies():
    """A policy file of the first format (no actor spec: derived from its config)."""
    policy = Policy.from_file(CELLS / "cells" / "base-s0" / "policy.msgpack")
    env, params = make(policy.config.env.id)
    assert (policy.spec.obs_size, policy.spec.cell) == (env.obs_size, "lstm")
    obs, _ = env.reset(jax.random.key(0), params)
    action, _ = policy.act(obs, policy.init_hidden(env.num_agents),
                           jax.numpy.ones(env.num_agents, bool), shielded=False)
    assert action.shape == (env.num_agents, 3) and np.all(np.abs(np.asarray(action)) <= 1)


def test_the_morl_tables_regenerate_from_the_committed_record(tmp_path):
    """`benchmarks/morl.py --from-record` rebuilds the MORL tables, robustness included, from
    the committed cells alone: byte for byte the committed morl.md."""
    import subprocess
    import sys

    out = tmp_path / "morl.json"
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "morl.py"), "--from-record",
         str(ROOT / "benchmarks" / "results" / "morl.json"), "--out", str(out),
         "--figure", str(tmp_path / "front.png")], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    made = out.with_suffix(".md").read_text()
    assert made == (ROOT / "benchmarks" / "results" / "morl.md").read_text()
    assert "every point, margin 0.5 | 101.5%" in made  # the lead depends on the margin
