"""Nothing lost: checkpoints round-trip, resume is exact, interruption saves, damage is found
and moved aside, failed writes stop cleanly and resume once fixed.

Most runs go through the CLI in this process (the `cli` fixture); the resume-exactness and
signal tests use real subprocesses, since that is what they are about.
"""

import errno
import json
import shutil
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import CONFIGS, final_arrays, metric_rows
from jaxuav import checkpoint, rundir
from jaxuav.host import session as runner
from jaxuav.config import load
from jaxuav.policy import Policy, PolicyLoadError
from jaxuav.mappo.trainer import Trainer, seed_keys

SMOKE = ["--config", str(CONFIGS / "smoke.toml"), "--no-progress"]


def saved_steps(run_dir):
    return sorted(int(p.name) for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit())


def start_training(run_dir, *overrides):
    """A training subprocess on the smoke config, for interrupting."""
    args = [sys.executable, "-m", "jaxuav.train", *SMOKE, "--out", str(run_dir), *overrides]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for(condition, timeout=300):
    deadline = time.time() + timeout
    while time.time() < deadline and not condition():
        time.sleep(0.2)


def test_full_state_round_trip(tmp_path):
    config = load(CONFIGS / "smoke.toml", ["env.num_obstacles=0", "num_seeds=2"])
    trainer = Trainer(config)
    state = jax.jit(jax.vmap(trainer.init))(seed_keys(config))
    state, _ = jax.jit(jax.vmap(lambda s: trainer.run(s, 1)))(state)
    mgr = checkpoint.manager(tmp_path, 2)
    checkpoint.save(mgr, 1, state, config.to_dict())
    restored = checkpoint.restore(mgr, 1, state, config.to_dict())
    data = lambda x: jax.random.key_data(x) if jax.dtypes.issubdtype(  # noqa: E731
        x.dtype, jax.dtypes.prng_key) else x
    a, b = jax.tree.leaves(state), jax.tree.leaves(restored)
    assert jax.tree.structure(state) == jax.tree.structure(restored)
    for x, y in zip(a, b):
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(np.asarray(data(x)), np.asarray(data(y)))


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A finished 16-update smoke run with checkpoints 8, 12, 16."""
    run_dir = tmp_path_factory.mktemp("finished") / "run"
    config = load(CONFIGS / "smoke.toml", ["total_timesteps=4096", "keep_checkpoints=3"])
    assert runner.run(config, run_dir, progress=False) == 0
    assert saved_steps(run_dir) == [8, 12, 16]
    return run_dir


def _copy(run_dir, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(run_dir, dst)
    return dst


@pytest.mark.slow
def test_resume_in_a_fresh_process_is_exact(finished_run, tmp_path, cli):
    split = tmp_path / "split"
    first = cli("train", *SMOKE, "--out", split, "total_timesteps=4096", "keep_checkpoints=3",
                "--max-updates", "4")
    assert first.returncode == 0 and "--resume" in first.stdout
    assert len(metric_rows(split)) == 4
    second = subprocess.run([sys.executable, "-m", "jaxuav.train", "--resume", str(split),
                             "--no-progress"], capture_output=True, text=True, timeout=600)
    assert second.returncode == 0, second.stderr[-2000:]
    assert metric_rows(split) == metric_rows(finished_run)  # none missing or repeated
    a, b = final_arrays(finished_run, 16), final_arrays(split, 16)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.slow
def test_sigterm_then_ctrl_c_save_and_resume_finishes(tmp_path, cli):
    """SIGTERM (what schedulers send) to a run, then Ctrl-C (SIGINT) to its resumed process:
    each finishes its chunk, saves, says how to resume; the last resume completes the run."""
    run_dir = tmp_path / "run"
    metrics = run_dir / "metrics.jsonl"
    first = start_training(run_dir, "total_timesteps=8192", "updates_per_chunk=2",
                           "checkpoint_every=100")
    for sig, proc in ((signal.SIGTERM, first), (signal.SIGINT, None)):
        if proc is None:  # the resumed process
            proc = subprocess.Popen([sys.executable, "-m", "jaxuav.train", "--resume",
                                     str(run_dir), "--no-progress"], stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
        done = len(metric_rows(run_dir)) if metrics.exists() else 0
        wait_for(lambda: metrics.exists() and len(metrics.read_text().splitlines()) > done)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 130, err[-2000:]
        assert "--resume" in err
        saved = saved_steps(run_dir)
        assert saved and saved[-1] == len(metric_rows(run_dir)) < 32
    finish = cli("train", "--resume", run_dir, "--no-progress")
    assert finish.returncode == 0, finish.stderr[-2000:]
    assert [r["update"] for r in metric_rows(run_dir)] == list(range(1, 33))


def truncate_one_array_file(run_dir, step):
    files = sorted(p for p in (run_dir / "checkpoints" / str(step) / "state").rglob("*")
                   if p.is_file() and p.stat().st_size > 0 and p.parent.name == "d")
    assert files
    files[0].write_bytes(files[0].read_bytes()[: files[0].stat().st_size // 3])


def test_damaged_latest_checkpoint_is_set_aside_and_the_work_saved_again(
        finished_run, tmp_path, cli):
    """The reported sequence: the latest checkpoint damaged (commit markers intact), resume,
    then load it for evaluation: the retrained state must be saved and readable."""
    run_dir = _copy(finished_run, tmp_path)
    rundir.trim_metrics(run_dir / "metrics.jsonl", 16)
    truncate_one_array_file(run_dir, 16)
    proc = cli("train", "--resume", run_dir, "--no-progress")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "checkpoint 16" in proc.stderr and "trying an earlier checkpoint" in proc.stderr
    moved = run_dir / "damaged_checkpoints" / "16-1"
    assert f"moved it to {moved}" in proc.stderr
    assert "checkpoint 16" in (moved / "REASON.txt").read_text()
    assert "at update 12" in proc.stdout and "done" in proc.stdout
    assert saved_steps(run_dir) == [8, 12, 16]  # the set-aside one does not count
    assert metric_rows(run_dir) == metric_rows(finished_run)
    retrained = final_arrays(run_dir, 16)
    for k, v in final_arrays(finished_run, 16).items():  # retrained exactly, and saved
        np.testing.assert_array_equal(retrained[k], v, err_msg=k)
    # What evaluation loads (its rollouts read no checkpoint): the retrained one.
    assert Policy.load(run_dir).step == 16


def test_evaluation_falls_back_past_a_damaged_checkpoint_and_names_it(
        finished_run, tmp_path, capsys):
    run_dir = _copy(finished_run, tmp_path)
    truncate_one_array_file(run_dir, 16)
    capsys.readouterr()
    step = Policy.load(run_dir).step
    assert step == 12
    assert "checkpoint 16" in capsys.readouterr().err
    with pytest.raises(PolicyLoadError, match=r"checkpoint 16.*readable checkpoints: \[8, 12\]"):
        Policy.load(run_dir, step=16)
    assert saved_steps(run_dir) == [8, 12, 16]  # evaluation never moves anything


def test_when_every_checkpoint_is_damaged_resume_says_so_then_restarts(
        finished_run, tmp_path, cli):
    run_dir = _copy(finished_run, tmp_path)
    for step in (8, 12, 16):
        truncate_one_array_file(run_dir, step)
    proc = cli("train", "--resume", run_dir, "--no-progress")
    assert proc.returncode == 2
    assert "Every checkpoint was damaged" in proc.stderr and "restarts the run" in proc.stderr
    assert sorted(p.name for p in (run_dir / "damaged_checkpoints").iterdir()) == [
        "12-1", "16-1", "8-1"]
    again = cli("train", "--resume", run_dir, "--no-progress", "--max-updates", "0")
    assert again.returncode == 0, again.stderr[-2000:]
    assert "starting it from update 0" in again.stdout and "damaged ones are kept" in again.stdout


def test_foreign_checkpoint_is_refused_with_the_difference(finished_run, tmp_path, cli):
    run_dir = _copy(finished_run, tmp_path)
    config = json.loads((run_dir / "config.json").read_text())
    config["env"]["num_uavs"] = 3
    (run_dir / "config.json").write_text(json.dumps(config))
    proc = cli("train", "--resume", run_dir, "--no-progress")
    assert proc.returncode == 2
    assert "different config" in proc.stderr and "env" in proc.stderr
    assert saved_steps(run_dir) == [8, 12, 16]  # foreign is not damaged: nothing moved


def test_deleted_commit_marker_falls_back(finished_run, tmp_path, cli):
    run_dir = _copy(finished_run, tmp_path)
    (run_dir / "checkpoints" / "16" / "commit_success.txt").unlink()
    proc = cli("train", "--resume", run_dir, "--no-progress", "--max-updates", "0")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "checkpoint 16: incomplete, missing commit_success.txt" in proc.stderr
    assert "at update 12" in proc.stdout
    assert (run_dir / "damaged_checkpoints" / "16-1").is_dir()


def test_stray_temporary_directory_is_ignored(finished_run, tmp_path, cli):
    run_dir = _copy(finished_run, tmp_path)
    stray = run_dir / "checkpoints" / "20.orbax-checkpoint-tmp-1234567"
    (stray / "state").mkdir(parents=True)
    (stray / "state" / "junk").write_bytes(b"\0" * 100)
    proc = cli("train", "--resume", run_dir, "--no-progress", "--max-updates", "0")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "at update 16" in proc.stdout


def test_other_format_version_is_refused_by_name(finished_run, tmp_path, cli):
    run_dir = _copy(finished_run, tmp_path)
    for step in (8, 12, 16):
        meta = run_dir / "checkpoints" / str(step) / "meta" / "metadata"
        data = json.loads(meta.read_text())
        data["format_version"] = 99
        meta.write_text(json.dumps(data))
    proc = cli("train", "--resume", run_dir, "--no-progress")
    assert proc.returncode == 2
    assert "checkpoint 16: format version 99" in proc.stderr
    assert "checkpoint 8: format version 99" in proc.stderr


def test_a_fresh_run_never_overwrites_a_run_with_checkpoints(finished_run, tmp_path, cli):
    run_dir = _copy(finished_run, tmp_path)
    before = (run_dir / "metrics.jsonl").read_text()
    proc = cli("train", *SMOKE, "--out", run_dir)
    assert proc.returncode == 2 and "--resume" in proc.stderr
    assert (run_dir / "metrics.jsonl").read_text() == before


@pytest.fixture
def poison_after(monkeypatch):
    """Poison the parameters with NaN once `update` updates are done, as a numerical blow-up
    inside the compiled step would."""
    def install(update: int):
        original = runner.Chunk.__call__

        def poisoned(self, state, env_params):
            if int(np.max(state.update)) >= update:
                state = state.replace(params=jax.tree.map(lambda x: x * jnp.nan, state.params))
            return original(self, state, env_params)

        monkeypatch.setattr(runner.Chunk, "__call__", poisoned)
    return install


@pytest.mark.slow
def test_non_finite_values_stop_the_run_and_keep_the_last_good_checkpoint(
        tmp_path, cli, poison_after, monkeypatch):
    run_dir = tmp_path / "run"
    poison_after(4)
    proc = cli("train", *SMOKE, "--out", run_dir)
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert "became non-finite at update 5" in proc.stderr
    assert "last good checkpoint (update 4)" in proc.stderr
    assert [r["update"] for r in metric_rows(run_dir)] == [1, 2, 3, 4]
    assert saved_steps(run_dir) == [4]
    arrays = final_arrays(run_dir, 4)
    assert all(np.isfinite(v).all() for k, v in arrays.items() if v.dtype.kind == "f")
    monkeypatch.undo()
    resumed = cli("train", "--resume", run_dir, "--no-progress")
    assert resumed.returncode == 0, resumed.stderr[-2000:]


@pytest.mark.slow
def test_debug_checks_name_the_first_non_finite_operation(tmp_path, cli, poison_after):
    poison_after(4)
    # One epoch of one minibatch, no recurrence, no range rays: the checked program is the
    # slowest to compile here.
    proc = cli("train", *SMOKE, "--out", tmp_path / "run", "debug_checks=true",
               "update_epochs=1", "num_minibatches=1", "rnn=none", "env.num_rays=0")
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert "debug check in updates 5-8" in proc.stderr and "nan" in proc.stderr.lower()
    assert "last good checkpoint (update 4)" in proc.stderr


def disk_full(*_args, **_kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


@pytest.mark.parametrize("what", ["checkpoint", pytest.param("metrics", marks=pytest.mark.slow)])
def test_a_failed_write_stops_cleanly_and_resume_works_once_fixed(
        finished_run, tmp_path, cli, monkeypatch, what):
    """Disk full on the second checkpoint (update 12), or on the metrics rows of updates
    13-16: the run stops naming the path and the last good checkpoint, and resumes exactly."""
    run_dir = tmp_path / "run"
    args = [*SMOKE, "--out", run_dir, "total_timesteps=4096", "keep_checkpoints=3"]
    if what == "checkpoint":
        original = checkpoint.save
        monkeypatch.setattr(checkpoint, "save", lambda mgr, step, *a: disk_full() if step == 12
                            else original(mgr, step, *a))
        named = f"could not write checkpoint 12 to {run_dir.absolute()}/checkpoints/12"
        last_good = 8
    else:
        original = rundir.MetricsLog.append
        monkeypatch.setattr(rundir.MetricsLog, "append", lambda log, rows: disk_full()
                            if rows[0]["update"] == 13 else original(log, rows))
        named = f"could not append updates 13-16 to {run_dir}/metrics.jsonl"
        last_good = 12
    proc = cli("train", *args)
    assert proc.returncode == 4, proc.stderr[-2000:]
    assert named in proc.stderr and "No space left on device" in proc.stderr
    assert f"The last good checkpoint: update {last_good}" in proc.stderr
    assert "--resume" in proc.stderr
    assert saved_steps(run_dir) == list(range(4, last_good + 1, 4))  # checkpoint_every 4
    monkeypatch.undo()  # the disk has room again
    resumed = cli("train", "--resume", run_dir, "--no-progress")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert metric_rows(run_dir) == metric_rows(finished_run)


def test_torn_metrics_line_is_skipped_and_trimmed(tmp_path):
    path = tmp_path / "metrics.jsonl"
    path.write_text('{"update": 1}\n{"update": 2}\n{"upd')
    assert rundir.read_metrics(path) == [{"update": 1}, {"update": 2}]
    rundir.trim_metrics(path, 1)
    assert path.read_text() == '{"update": 1}\n'


def test_first_signal_requests_a_stop_and_a_second_quits_at_once():
    """The handler logic, in process (two real signals to a subprocess can coalesce)."""
    from jaxuav.host.interrupt import Interrupt as _Interrupt

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with pytest.raises(KeyboardInterrupt):
        with _Interrupt() as stop:
            signal.raise_signal(signal.SIGTERM)  # runs the handler before returning
            assert stop.requested  # the first one only asks the loop to stop after the chunk
            signal.raise_signal(signal.SIGINT)
            pytest.fail("the second signal should have raised KeyboardInterrupt")
    assert {s: signal.getsignal(s) for s in before} == before  # handlers restored
