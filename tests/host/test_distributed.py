"""Two processes on this host as one run (`python -m jaxuav.train --distributed`): JAX's
distributed runtime joins them, CPU collectives cross between them, each steps half the envs.

The run must equal a one-process run of the same config (to float tolerance: the gradient's
sum over envs is reduced across processes in another order), only process 0 may write the run's
files, a stopped run resumes with the same number of processes and is refused, naming the
flag, with another; a process that finds no coordinator says so within its timeout.
"""

import json
import socket
import subprocess
import sys

import numpy as np
import pytest

from conftest import CONFIGS, final_arrays, metric_rows

OVERRIDES = ["total_timesteps=1024", "updates_per_chunk=2", "checkpoint_every=2"]  # 4 updates
TRAIN = [sys.executable, "-m", "jaxuav.train", "--no-progress"]
SMOKE = ["--config", str(CONFIGS / "smoke.toml")]


def train(*args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run([*TRAIN, *args], capture_output=True, text=True,
                          timeout=timeout)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def both(*args: str) -> list[subprocess.CompletedProcess]:
    """`python -m jaxuav.train --distributed ARGS` as processes 0 and 1 of one run."""
    address = f"127.0.0.1:{free_port()}"
    procs = [subprocess.Popen([*TRAIN, *args, "--distributed", "--coordinator", address,
                               "--num-processes", "2", "--process-id", str(i),
                               "--coordinator-timeout", "60"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    out = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=600)
        out.append(subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr))
    return out


def close(a: float, b: float, tol: float = 1e-4) -> bool:
    return abs(a - b) <= tol * max(1.0, abs(b))


@pytest.mark.slow
def test_two_processes_train_as_one_and_resume_only_with_two(tmp_path):
    one = tmp_path / "one"
    reference = train(*SMOKE, "--out", str(one), *OVERRIDES)
    assert reference.returncode == 0, reference.stderr[-3000:]
    run_dir = tmp_path / "two"

    first = both(*SMOKE, "--out", str(run_dir), "--max-updates", "2", "devices=auto",
                 *OVERRIDES)
    for i, p in enumerate(first):
        assert p.returncode == 0, f"process {i}:\n{p.stdout[-1500:]}\n{p.stderr[-3000:]}"
    assert "on 2 cpu device(s), process 0 of 2" in first[0].stdout
    assert "process 1 of 2" in first[1].stdout

    alone = train("--resume", str(run_dir))
    assert alone.returncode == 2
    assert "saved by a run of 2 process(es), but this run has 1 (--num-processes)" \
        in alone.stderr, alone.stderr[-2000:]

    second = both("--resume", str(run_dir))
    for i, p in enumerate(second):
        assert p.returncode == 0, f"process {i}:\n{p.stdout[-1500:]}\n{p.stderr[-3000:]}"
    assert f"resumed {run_dir} at update 2/4" in second[0].stdout
    assert "done in" in second[0].stdout and "done in" not in second[1].stdout

    # Process 0 alone wrote the metrics: each update once, as the one-process run has them.
    rows, ref = metric_rows(run_dir), metric_rows(one)
    assert [r["update"] for r in rows] == [1, 2, 3, 4]
    for a, b in zip(rows, ref):
        bad = {k: (a[k], b[k]) for k in b if isinstance(b[k], float) and not close(a[k], b[k])}
        assert not bad, f"update {a['update']}: {bad}"
    assert json.loads((run_dir / "summary.json").read_text())["updates"] == 4
    a, b = final_arrays(run_dir, 4), final_arrays(one, 4)
    assert a.keys() == b.keys()
    worst = max(float(np.max(np.abs(a[k] - b[k]), initial=0.0)) for k in a
                if k.startswith("params"))
    assert worst < 1e-3, worst


def test_a_process_that_finds_no_coordinator_says_so_within_its_timeout(tmp_path):
    done = train(*SMOKE, "--out", str(tmp_path / "run"), "--distributed",
                 "--coordinator", f"127.0.0.1:{free_port()}", "--num-processes", "2",
                 "--process-id", "1", "--coordinator-timeout", "2", timeout=120)
    assert done.returncode == 2
    assert "--coordinator: process 1 of 2 found nothing at 127.0.0.1:" in done.stderr
    assert "within 2 s: start process 0 there" in done.stderr
    assert not (tmp_path / "run").exists()
