"""Nothing lost: checkpoints round-trip, resume is exact, interruption saves, damage is found."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from jaxuav import checkpoint
from jaxuav.config import load
from jaxuav.runner import seed_keys
from jaxuav.train import Trainer

SMOKE = ["--config", "configs/smoke.toml", "--no-progress"]
TIMING = ("steps_per_s", "time_s")


def train(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "jaxuav.train", *args], capture_output=True,
                          text=True, timeout=timeout)


def start_training(run_dir, *overrides):
    """A training subprocess on the smoke config, for interrupting."""
    args = [sys.executable, "-m", "jaxuav.train", *SMOKE, "--out", str(run_dir), *overrides]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for(condition, timeout=300):
    deadline = time.time() + timeout
    while time.time() < deadline and not condition():
        time.sleep(0.2)


def rows(run_dir):
    out = []
    for line in (run_dir / "metrics.jsonl").read_text().splitlines():
        row = json.loads(line)
        out.append({k: v for k, v in row.items() if k not in TIMING})
    return out


def final_arrays(run_dir, step):
    mgr = checkpoint.manager(run_dir, 3)
    arrays = mgr.restore(step, args=checkpoint.ocp.args.Composite(
        state=checkpoint.ocp.args.StandardRestore())).state
    mgr.close()
    return {k: np.asarray(v) for k, v in arrays.items()}


def test_full_state_round_trip(tmp_path):
    config = load("configs/smoke.toml", ["env.num_obstacles=0", "num_seeds=2"])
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


def test_resume_in_a_fresh_process_is_exact(tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert train(*SMOKE, "--out", str(straight)).returncode == 0
    first = train(*SMOKE, "--out", str(split), "--max-updates", "4")
    assert first.returncode == 0 and "--resume" in first.stdout
    assert len(rows(split)) == 4
    second = train("--resume", str(split), "--no-progress")
    assert second.returncode == 0, second.stderr[-2000:]
    assert rows(split) == rows(straight)  # no row missing, none repeated, same numbers
    a, b = final_arrays(straight, 8), final_arrays(split, 8)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_saves_then_resume_finishes(tmp_path, sig):
    run_dir = tmp_path / "run"
    proc = start_training(run_dir, "total_timesteps=8192", "updates_per_chunk=2",
                          "checkpoint_every=100")
    metrics = run_dir / "metrics.jsonl"
    wait_for(lambda: metrics.exists() and metrics.read_text().strip())
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err[-2000:]
    assert "--resume" in err
    saved = sorted(int(p.name) for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit())
    assert saved and saved[-1] == len(rows(run_dir)) < 32
    done = train("--resume", str(run_dir), "--no-progress")
    assert done.returncode == 0, done.stderr[-2000:]
    assert [r["update"] for r in rows(run_dir)] == list(range(1, 33))


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("finished") / "run"
    proc = train(*SMOKE, "--out", str(run_dir), "keep_checkpoints=3")
    assert proc.returncode == 0
    return run_dir


def _copy(run_dir, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(run_dir, dst)
    return dst


def test_damaged_latest_checkpoint_falls_back_to_previous(finished_run, tmp_path):
    run_dir = _copy(finished_run, tmp_path)
    files = [p for p in (run_dir / "checkpoints" / "8" / "state").rglob("*")
             if p.is_file() and p.stat().st_size > 0 and "d" == p.parent.name]
    assert files
    for f in files:  # truncate the array data files of the latest checkpoint
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 3])
    proc = train("--resume", str(run_dir), "--no-progress", "--max-updates", "0")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "checkpoint 8" in proc.stderr and "trying an earlier checkpoint" in proc.stderr
    assert "resumed" in proc.stdout and "at update 4" in proc.stdout


def test_foreign_checkpoint_is_refused_with_the_difference(finished_run, tmp_path):
    run_dir = _copy(finished_run, tmp_path)
    config = json.loads((run_dir / "config.json").read_text())
    config["env"]["num_uavs"] = 3
    (run_dir / "config.json").write_text(json.dumps(config))
    proc = train("--resume", str(run_dir), "--no-progress")
    assert proc.returncode != 0
    assert "different config" in proc.stderr and "env" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_deleted_commit_marker_falls_back(finished_run, tmp_path):
    run_dir = _copy(finished_run, tmp_path)
    (run_dir / "checkpoints" / "8" / "commit_success.txt").unlink()
    proc = train("--resume", str(run_dir), "--no-progress", "--max-updates", "0")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "checkpoint 8: incomplete, missing commit_success.txt" in proc.stderr
    assert "at update 4" in proc.stdout


def test_stray_temporary_directory_is_ignored(finished_run, tmp_path):
    run_dir = _copy(finished_run, tmp_path)
    stray = run_dir / "checkpoints" / "12.orbax-checkpoint-tmp-1234567"
    (stray / "state").mkdir(parents=True)
    (stray / "state" / "junk").write_bytes(b"\0" * 100)
    proc = train("--resume", str(run_dir), "--no-progress", "--max-updates", "0")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "at update 8" in proc.stdout


def test_other_format_version_is_refused_by_name(finished_run, tmp_path):
    run_dir = _copy(finished_run, tmp_path)
    for step in (4, 8):
        meta = run_dir / "checkpoints" / str(step) / "meta" / "metadata"
        data = json.loads(meta.read_text())
        data["format_version"] = 99
        meta.write_text(json.dumps(data))
    proc = train("--resume", str(run_dir), "--no-progress")
    assert proc.returncode == 2
    assert "checkpoint 8: format version 99" in proc.stderr
    assert "checkpoint 4: format version 99" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_non_finite_values_stop_the_run_and_keep_the_last_good_checkpoint(tmp_path):
    run_dir = tmp_path / "run"
    env = dict(os.environ, JAXUAV_TEST_NAN_AFTER_UPDATE="4")
    proc = subprocess.run([sys.executable, "-m", "jaxuav.train", *SMOKE, "--out", str(run_dir)],
                          capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert "became non-finite at update 5" in proc.stderr
    assert "last good checkpoint (update 4)" in proc.stderr
    assert [r["update"] for r in rows(run_dir)] == [1, 2, 3, 4]
    saved = sorted(int(p.name) for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit())
    assert saved == [4]
    arrays = final_arrays(run_dir, 4)
    assert all(np.isfinite(v).all() for k, v in arrays.items() if v.dtype.kind == "f")
    resumed = train("--resume", str(run_dir), "--no-progress")
    assert resumed.returncode == 0, resumed.stderr[-2000:]


def test_debug_checks_name_the_first_non_finite_operation(tmp_path):
    run_dir = tmp_path / "run"
    env = dict(os.environ, JAXUAV_TEST_NAN_AFTER_UPDATE="4")
    proc = subprocess.run([sys.executable, "-m", "jaxuav.train", *SMOKE, "--out", str(run_dir),
                           "debug_checks=true"],
                          capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert "debug check in updates 5-8" in proc.stderr and "nan" in proc.stderr.lower()
    assert "last good checkpoint (update 4)" in proc.stderr


def test_first_signal_requests_a_stop_and_a_second_quits_at_once():
    """The handler logic, in process (two real signals to a subprocess can coalesce)."""
    from jaxuav.runner import _Interrupt

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with pytest.raises(KeyboardInterrupt):
        with _Interrupt() as stop:
            signal.raise_signal(signal.SIGTERM)  # runs the handler before returning
            assert stop.requested  # the first one only asks the loop to stop after the chunk
            signal.raise_signal(signal.SIGINT)
            pytest.fail("the second signal should have raised KeyboardInterrupt")
    assert {s: signal.getsignal(s) for s in before} == before  # handlers restored
