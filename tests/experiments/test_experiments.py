"""The experiments runner: --quick of every experiment, resume, refusal of foreign folders."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import jax
import numpy as np
import pytest

from jaxuav import config as jconfig
from jaxuav.experiments import EXPERIMENTS
from jaxuav.experiments.__main__ import main
from jaxuav.experiments.cells import current_spec, num_agents, scene_overrides, train_cell
from jaxuav.experiments.grid import Cell, GridError, Store, run_all
from jaxuav.host.session import run
from jaxuav.policy import Policy

FIGURES = {"ctde-vs-independent": "ctde-vs-independent.png",
           "rnn-placement": "rnn-placement.png", "test-stage": "test-stage.png",
           "planning-speed": "planning-speed.png", "trade-off": "trade-off-behaviour.png",
           "trade-off-progress-in-time": "trade-off-behaviour.png"}


@pytest.fixture(scope="module")
def quick(tmp_path_factory):  # minutes: the tests that use it are marked slow
    """Every experiment at --quick size, into one results folder (cells are shared), as a
    user runs it (compiled with the suite's flags, which it inherits)."""
    out = tmp_path_factory.mktemp("experiments")
    done = subprocess.run([sys.executable, "-m", "jaxuav.experiments", "all", "--quick",
                           "--out", str(out)], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return out


def _intervals(tree):
    """Every {"mean", "ci95"} in a JSON tree."""
    if isinstance(tree, dict):
        if "mean" in tree and "ci95" in tree:
            yield tree
        for v in tree.values():
            yield from _intervals(v)
    elif isinstance(tree, list):
        for v in tree:
            yield from _intervals(v)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_quick_writes_every_table_and_figure(quick, name):
    report = quick / name
    data = json.loads((report / "results.json").read_text())
    assert data["missing"] == [], f"{name}: cells missing after a complete quick run"
    assert (report / FIGURES[name]).stat().st_size > 10_000
    md = (report / "results.md").read_text()
    assert "Missing cells" not in md and "| " in md
    assert list(_intervals(data)), f"{name}: no confidence intervals reported"


@pytest.mark.slow
def test_quick_tables_hold_every_promised_row(quick):
    ctde = json.loads((quick / "ctde-vs-independent" / "results.json").read_text())
    assert len(ctde["table"]) == 4 and all(v == 2 for v in ctde["seeds"].values())
    assert [a["num_uavs"] for a in ctde["answers"]] == [2, 4]  # the quick team sizes
    assert set(ctde["check_2x"]) == {"centralised", "local"}
    rnn = json.loads((quick / "rnn-placement" / "results.json").read_text())
    # --quick: one static scene (default) and one moving (dynamic), reduced and faulty left out.
    assert set(rnn["tables"]) == {"default", "dynamic"}
    assert set(rnn["check"]) == {"none", "both"} and all(rnn["check"]["both"])
    best = rnn["best_lstm_placement"]["default"]
    assert best in ("actor", "critic", "both")
    chosen = rnn["selection"]["default"]  # on the selection key's scenarios, not the reported
    assert set(chosen) == {"actor", "critic", "both"} and max(chosen, key=chosen.get) == best
    assert set(rnn["tables"]["default"]) == {"no RNN", "LSTM in actor", "LSTM in critic",
                                             "LSTM in both", f"GRU in {best}"}
    speed = rnn["convergence"]["default"]  # how fast each placement learns
    assert set(speed) == {"none", "actor", "critic", "both", f"gru-{best}"}
    assert speed["none"]["minus_none"] is None and speed["both"]["minus_none"]["ci95"]
    # The moving world (--quick: its dynamic scene): no GRU, the frame-stacking baseline, and
    # the best placement through the filter beside the planners.
    best = rnn["best_lstm_placement"]["dynamic"]
    assert set(rnn["tables"]["dynamic"]) == {"no RNN", "LSTM in actor", "LSTM in critic",
                                             "LSTM in both", "frame stack (4), no RNN"}
    assert {"frames-4 - none", f"{best} - frames-4"} <= set(rnn["answers"]["dynamic"])
    assert set(rnn["dynamic_safety"]) == {
        f"{'LSTM in ' + best} + safety filter", "reference controller",
        "reference controller + safety filter", "particle swarm (PSO)"}
    assert "faulty" not in rnn["tables"]  # the full size only
    stage = json.loads((quick / "test-stage" / "results.json").read_text())
    assert set(stage["scenes"]) == {"UAV-v0", "UAV-windy-v0", "UAV-8-v0"}  # --quick: no dense
    for scene, rows in stage["scenes"].items():
        assert {"reference controller", "particle swarm (PSO)", "random"} <= set(rows), scene
        assert not any("best seed" in k for k in rows), scene  # chosen on reporting data
        assert f"GRU in {rnn['best_lstm_placement']['default']}, all seeds" in rows, scene
        crashed = rows["MAPPO (CTDE, LSTM in both), all seeds"]["crash_rate"]
        uavs = num_agents(jconfig.override(jconfig.load("smoke"), scene_overrides(scene)))
        assert crashed["trials"] == 2 * 32 * uavs  # both seeds' 32 episodes each, pooled
        reference = rows["reference controller"]["crash_rate"]
        assert reference["trials"] == 160 * uavs  # ten times the common 16 episodes
        tests = stage["crashes_vs_reference"][scene]["MAPPO (CTDE, LSTM in both), all seeds"]
        assert {t["verdict"] for t in tests.values()} <= {"fewer", "more", "not shown"}
        paired = stage["differences"][scene]["MAPPO (CTDE, LSTM in both)"]
        assert set(paired) == {"reference controller", "reference + safety filter",
                               "particle swarm (PSO)"}
        assert all(d["n"] == 2 and d["verdict"] in ("higher", "lower", "level")
                   for d in paired.values())
    trade = json.loads((quick / "trade-off" / "results.json").read_text())
    assert set(trade["front"]) == {"(0.00, 0.50, 0.50)", "(0.00, 0.00, 1.00) filter in training"}
    for row in trade["front"].values():  # every fixed policy flown bare and through the filter
        assert row["seeds"] == 2 and row["filtered"]["crash_rate"]["trials"] == 2 * 16 * 2
    assert set(trade["methods"]) == {"uniform ω", "ω as relative importance"}
    for method in trade["methods"]:
        r = trade["methods"][method]  # every ω of the grid and the three contrasts
        assert r["seeds"] == 2 and len(r["at"]) == 18 and "(0.80, 0.10, 0.10)" in r["at"]
        # Paired by seed against each fixed ω, both flown bare and both through the filter.
        for paired_by in ("return_minus_fixed", "return_minus_fixed_filtered"):
            assert set(r[paired_by]) == {"(0.00, 0.50, 0.50)", "(0.00, 0.00, 1.00)"}
            assert all(d["seeds"] == 2 for d in r[paired_by].values())
        assert {"return_at_least_fixed", "return_at_least_fixed_filtered",
                "filtered_crashes"} <= set(r["goals"])
    assert set(trade["check_2x"]) == {"(0.00, 0.50, 0.50)"}
    # The same front under progress in r_time: every one of its policies trained so.
    variant = json.loads((quick / "trade-off-progress-in-time" / "results.json").read_text())
    assert set(variant["front"]) == set(trade["front"])
    assert set(variant["methods"]) == {"ω as relative importance"}
    trained = {p.name for p in (quick / "cells").iterdir() if not p.name.startswith(
        ("fly-", "front-"))}
    assert len({n for n in trained if "env.progress_in_time=true" in n}) == 2 * 2 + 2 + 1
    speed = json.loads((quick / "planning-speed" / "results.json").read_text())
    assert {(r["num_uavs"], r["planner"]) for r in speed["rows"]} == {
        (n, p) for n in (2, 4) for p in ("MAPPO policy", "MAPPO policy + filter",
                                                "PSO re-plan")}
    for n in ("2", "4"):  # quality over every CTDE seed, bare and filtered, paired with PSO's
        for label in ("MAPPO policy", "MAPPO policy + filter"):
            seeds = speed["over_seeds"][n][label]
            assert seeds["seeds"] == 2 and seeds["difference"]["n"] == 2
            assert seeds["per_decision_ratio"] > 0


@pytest.mark.slow
def test_a_rerun_skips_finished_cells_and_report_reads_them(quick, capsys):
    assert main(["ctde-vs-independent", "--quick", "--out", str(quick)]) == 0
    out = capsys.readouterr().out
    assert "10/10 cells finished already" in out and "] " not in out.split("already")[1][:3]
    assert main(["test-stage", "--quick", "--out", str(quick), "--report"]) == 0


@pytest.mark.slow
def test_foreign_folders_and_unknown_names_are_refused(quick, capsys):
    (quick / "planning-speed" / "manifest.json").write_text(
        json.dumps({**json.loads((quick / "planning-speed" / "manifest.json").read_text()),
                    "episodes": 7}))
    assert main(["planning-speed", "--quick", "--out", str(quick)]) == 2
    assert "episodes: 7 (folder) != 16 (asked)" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["fig-9"])
    assert "known: ctde-vs-independent, rnn-placement" in capsys.readouterr().err


def _without_timings(results: dict) -> dict:
    return {k: v for k, v in results.items() if k not in ("cells", "cpu_s")}


@pytest.mark.slow
def test_a_ray_dispatched_grid_gives_the_local_runners_tables(quick, tmp_path, capsys):
    """One seed of the quick ctde grid on a local Ray instance (this machine's cores: two
    workers here): two of its cells (the local critic at 2 and 4 UAVs, a program each) run as
    Ray tasks, the others copied from the local runner's folder; the tables must be the local
    runner's."""
    pytest.importorskip("ray")
    on_ray = tmp_path / "ray"
    for cell in ("base-s0", "env.num_uavs=4-s0", "env.num_uavs=4,total_timesteps=4096-s0",
                 "critic=local,env.num_uavs=4,total_timesteps=4096-s0"):
        shutil.copytree(quick / "cells" / cell, on_ray / "cells" / cell)
    done = subprocess.run([sys.executable, "-m", "jaxuav.experiments", "ctde-vs-independent",
                           "--quick", "--seeds", "1", "--out", str(on_ray), "--ray", "local"],
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "4/6 cells finished already" in done.stdout and "[6/6]" in done.stdout
    assert main(["ctde-vs-independent", "--quick", "--seeds", "1", "--out", str(quick),
                 "--report", "--report-dir", str(tmp_path / "local")]) == 0
    local = json.loads((tmp_path / "local" / "ctde-vs-independent" / "results.json").read_text())
    remote = json.loads((on_ray / "ctde-vs-independent" / "results.json").read_text())
    assert _without_timings(remote) == _without_timings(local)
    # An address where no cluster listens is refused by name, within its timeout.
    capsys.readouterr()
    assert main(["ctde-vs-independent", "--quick", "--seeds", "1", "--out", str(on_ray),
                 "--ray", "127.0.0.1:1", "--ray-timeout", "1"]) == 2
    assert "--ray: this process found nothing at 127.0.0.1:1 within 1 s" in \
        capsys.readouterr().err


def _toy(name, spec, calls, keeps=()):
    def work(spec, cell_dir):
        calls.append(name)
        for f in keeps:
            (cell_dir / f).write_text("made")
        return {"value": spec["x"] * 2}
    return Cell(name, spec, work, keeps=keeps)


def test_store_skips_finished_reruns_corrupted_refuses_mismatched(tmp_path, capsys):
    calls = []
    cells = [_toy(f"c{i}", {"kind": "toy", "x": i}, calls) for i in range(3)]
    store = Store(tmp_path)
    records = run_all(store, lambda rec: cells, log=lambda s: None)
    assert calls == ["c0", "c1", "c2"] and records["c2"]["result"] == {"value": 4}
    (tmp_path / "cells" / "c1" / "cell.json").write_text('{"spec": {"kind": "to')  # torn
    run_all(store, lambda rec: cells, log=lambda s: None)
    assert calls[3:] == ["c1"] and "corrupted" in capsys.readouterr().out
    changed = [_toy("c0", {"kind": "toy", "x": 9}, calls)]
    with pytest.raises(GridError, match=r"c0 .* differs in: x: 0 \(folder\) != 9 \(asked\)"):
        run_all(store, lambda rec: changed, log=lambda s: None)
    (tmp_path / "cells" / "c2" / "cell.json").unlink()
    (tmp_path / "cells" / "c2" / ".lock").write_text("1@elsewhere")  # held by another host
    records = run_all(store, lambda rec: cells, log=lambda s: None)
    assert "c2" not in records and calls[4:] == []
    # A finished cell whose kept file (a training cell's policy) is gone is run again.
    keeper = [_toy("k", {"kind": "toy", "x": 1}, calls, keeps=("policy.msgpack",))]
    run_all(store, lambda rec: keeper, log=lambda s: None)
    (tmp_path / "cells" / "k" / "policy.msgpack").unlink()
    run_all(store, lambda rec: keeper, log=lambda s: None)
    assert calls[4:] == ["k", "k"]
    assert "is incomplete (policy.msgpack missing)" in capsys.readouterr().out


@pytest.mark.slow
def test_an_interrupted_training_cell_resumes_from_its_checkpoint(tmp_path, capsys):
    base = jconfig.load("smoke", ["checkpoint_every=4", "updates_per_chunk=4",
                                  "total_timesteps=2048"])
    cell = train_cell(base, [], seed=3, episodes=8)
    run_dir = tmp_path / "cells" / cell.name / "run"
    # A killed invocation: half the updates done and checkpointed, no cell.json.
    assert run(jconfig.from_dict(cell.spec["config"]), run_dir, progress=False,
               max_updates=4) == 0
    capsys.readouterr()
    record = Store(tmp_path).run(cell)
    assert f"resumed {run_dir} at update 4/8" in capsys.readouterr().out
    updates = [r["update"] for r in map(json.loads, (run_dir / "metrics.jsonl").open())]
    assert updates == list(range(1, 9))
    assert len(record["result"]["curve"]["env_steps"]) == 8
    assert record["jax"] == jax.__version__  # results are labelled with the release
    # The cell's policy is taken from the trained state in memory: the very policy that its
    # last checkpoint gives back.
    saved = Policy.from_file(tmp_path / "cells" / cell.name / "policy.msgpack")
    loaded = Policy.load(run_dir)
    assert (saved.config, saved.spec, saved.step) == (loaded.config, loaded.spec, 8)
    assert jax.tree.structure(saved.params) == jax.tree.structure(loaded.params)
    for a, b in zip(jax.tree.leaves(saved.params), jax.tree.leaves(loaded.params)):
        np.testing.assert_array_equal(a, b)
    # A record written before a config key existed is that key at its default, not foreign.
    path = tmp_path / "cells" / cell.name / "cell.json"
    old = json.loads(path.read_text())
    del old["spec"]["config"]["tensorboard"]
    path.write_text(json.dumps(old))
    assert Store(tmp_path, current_spec).read(cell)["result"] == record["result"]
    with pytest.raises(GridError, match="config.tensorboard: only in this run"):
        Store(tmp_path).read(cell)


def test_trade_off_goals_count_the_share_of_the_safe_range_a_method_covers():
    """The coverage goals: a method's span as a share of the safe fixed policies' coverage
    range (and of those that fly: the hover at safety only left out), clipped to the range;
    unsafe fixed flights do not count; time first against the fastest safe flight."""
    from jaxuav.experiments.trade_off import _goals, _safe_reach

    def flight(coverage, crashed, time_s=None):
        return {"coverage": {"mean": coverage}, "crash_rate": {"mean": crashed},
                "time_to_target_s": {"mean": time_s} if time_s else None}

    rows = {((0.0, 1.0, 0.0), ""): {"bare": flight(0.15, 0.0), "filtered": None},  # hovers
            ((0.0, 0.25, 0.75), ""): {"bare": flight(0.76, 0.03),  # unsafe bare, safe filtered
                                      "filtered": flight(0.80, 0.001, 50.0)},
            ((0.75, 0.25, 0.0), ""): {"bare": flight(0.55, 0.01, 19.0), "filtered": None},
            ((0.0, 0.0, 1.0), "filter in training"): {"bare": flight(0.74, 0.84),
                                                      "filtered": flight(0.96, 0.002)}}
    safe = _safe_reach(rows)
    assert safe["coverage"] == [0.15, 0.96] and safe["coverage_flying"] == [0.55, 0.96]
    assert safe["fastest_s"] == 19.0 and len(safe["members"]) == 4
    method = {"return_minus_fixed": {"(0.75, 0.25, 0.00)": {"holds": True}},
              "return_minus_fixed_filtered": {"(0.75, 0.25, 0.00)": {"holds": False}},
              "coverage_span_filtered": [0.50, 0.88], "worst_crash_filtered": {"mean": 0.004},
              "time_first_time_to_target_filtered": 19.9}
    goals = _goals(method, safe)
    assert goals["coverage_share"] == pytest.approx((0.88 - 0.50) / (0.96 - 0.15))
    assert goals["coverage_share_flying"] == pytest.approx((0.88 - 0.55) / (0.96 - 0.55))
    assert not goals["coverage_span"]  # 47% of the whole range, short of 80%
    assert goals["time_first_within"]  # 19.9 s <= 1.05 x 19.0 s
    assert goals["return_at_least_fixed"] and not goals["return_at_least_fixed_filtered"]
    assert goals["filtered_crashes"]
