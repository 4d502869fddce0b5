"""Nothing lost, ever: SIGKILL at many moments of a run, then resume, and the run ends exactly
as an uninterrupted one.

One run directory is driven through a chain of processes, each killed at a different moment
(while writing config.json, compiling, inside a chunk, appending metrics, saving a checkpoint,
trimming metrics on resume, writing the summary) and the next one resumes it. After each kill:
the complete metrics rows are updates 1..m, each once (only the last line may be torn), and the
latest complete checkpoint is at most one chunk behind m; the next `--resume` says where it
resumed (or plainly that there is nothing to resume yet). The last process finishes the run,
whose metrics and final state must equal those of an uninterrupted run bit for bit.
"""

import json
import select
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import CONFIGS, Result, final_arrays, metric_rows
from jaxuav.host import session as runner
from jaxuav.config import load

HARNESS = Path(__file__).with_name("crash_harness.py")
CHUNK = 2
OVERRIDES = ["total_timesteps=4096", f"updates_per_chunk={CHUNK}",
             f"checkpoint_every={CHUNK}", "keep_checkpoints=2"]  # 16 updates, 8 chunks
SMOKE = ["--config", str(CONFIGS / "smoke.toml"), "--no-progress"]

# (kill point, occurrence in that process, delay in s); the first two start the run afresh,
# every later one resumes it.
CHAIN = [
    ("rewrite", 1, 0.0),   # config.json half written: nothing to resume yet
    ("compile", 1, 0.2),   # config.json there, no checkpoint
    ("chunk", 1, 0.05),    # inside updates 1-2
    ("metrics", 1, 0.0),   # rows of updates 1-2 torn mid-line
    ("save", 1, 0.05),     # inside the save of checkpoint 2
    ("saved", 1, 0.0),     # checkpoint 2 complete, before the next chunk
    ("rewrite", 1, 0.0),   # trimming metrics.jsonl on resume
    ("metrics", 2, 0.0),
    ("save", 2, 0.1),      # inside a save that also prunes an old checkpoint (keep 2)
    ("compile", 1, 0.3),   # compiling in a resumed process
    ("finish", 1, 0.0),    # after the final checkpoint, before summary.json
    ("rewrite", 2, 0.0),   # summary.json half written (call 1 is the trim)
]


class Harness:
    """`crash_harness.py --serve`: one process that imported jaxuav once and forks a run per
    call (a fresh interpreter per kill would spend most of its time importing)."""

    def __init__(self, tmp: Path):
        self.tmp, self.calls = tmp, 0
        self.proc = subprocess.Popen([sys.executable, str(HARNESS), "--serve"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def __call__(self, point: str, n: int, delay: float, *args) -> Result:
        self.calls += 1
        out, err = (self.tmp / f"{self.calls}.{s}" for s in ("out", "err"))
        request = {"point": point, "n": n, "delay": delay, "args": [str(a) for a in args],
                   "stdout": str(out), "stderr": str(err)}
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        ready, _, _ = select.select([self.proc.stdout], [], [], 600)
        assert ready, f"the harness run {request} did not end within 600 s"
        code = json.loads(self.proc.stdout.readline())["returncode"]
        return Result(code, out.read_text(), err.read_text())

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


def complete_checkpoints(run_dir: Path) -> list[int]:
    root = run_dir / "checkpoints"
    if not root.exists():
        return []
    return sorted(int(p.name) for p in root.iterdir()
                  if p.name.isdigit() and (p / "commit_success.txt").exists())


def check_after_kill(run_dir: Path) -> int:
    """Invariants that must hold whenever the process dies; returns the resume point."""
    path = run_dir / "metrics.jsonl"
    lines = path.read_text().splitlines() if path.exists() else []
    parsed = []
    for i, line in enumerate(lines):
        try:
            parsed.append(json.loads(line)["update"])
        except json.JSONDecodeError:
            assert i == len(lines) - 1, f"torn metrics line {i + 1} is not the last"
    assert parsed == list(range(1, len(parsed) + 1)), parsed
    saved = complete_checkpoints(run_dir)
    resume_at = saved[-1] if saved else 0
    assert len(parsed) - resume_at <= CHUNK, (parsed, saved)  # at most one chunk lost
    return resume_at


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("straight") / "run"
    config = load(CONFIGS / "smoke.toml", OVERRIDES)
    assert runner.run(config, run_dir, progress=False) == 0
    return run_dir


@pytest.fixture
def harness(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    serving = Harness(logs)
    yield serving
    serving.close()


@pytest.mark.slow
def test_sigkill_at_any_moment_loses_at_most_a_chunk_and_resume_is_exact(
        tmp_path, uninterrupted, harness):
    run_dir = tmp_path / "run"
    fresh = [*SMOKE, "--out", str(run_dir), *OVERRIDES]
    resume = ["--resume", str(run_dir), "--no-progress"]
    resume_at = None
    for i, (point, n, delay) in enumerate(CHAIN):
        where = f"kill {i + 1} ({point} #{n} +{delay}s)"
        resuming = i >= 2
        proc = harness(point, n, delay, *(resume if resuming else fresh))
        if resuming:  # the resume itself went through before this kill
            said = (f"resumed {run_dir} at update {resume_at}/" if resume_at
                    else f"no checkpoint in {run_dir}: starting it from update 0")
            assert said in proc.stdout, f"{where}: {proc.stdout[-1500:]}{proc.stderr[-1500:]}"
        assert proc.returncode == -9, f"{where}: not killed\n{proc.stderr[-2000:]}"
        resume_at = check_after_kill(run_dir)
        if i == 0:  # killed before the run's config was on disk: plainly nothing to resume
            assert not (run_dir / "config.json").exists()
            told = subprocess.run([sys.executable, "-m", "jaxuav.train", *resume],
                                  capture_output=True, text=True, timeout=600)
            assert told.returncode == 2 and "nothing to resume yet" in told.stderr, told.stderr
    assert (run_dir / "checkpoints" / "16").exists() and not (run_dir / "summary.json").exists()
    last = subprocess.run([sys.executable, "-m", "jaxuav.train", *resume], capture_output=True,
                          text=True, timeout=600)
    assert last.returncode == 0, last.stderr[-2000:]
    assert f"resumed {run_dir} at update 16/16" in last.stdout and "done" in last.stdout
    assert metric_rows(run_dir) == metric_rows(uninterrupted)  # each update once, same numbers
    a, b = final_arrays(run_dir, 16), final_arrays(uninterrupted, 16)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["final"] == json.loads((uninterrupted / "summary.json").read_text())["final"]
