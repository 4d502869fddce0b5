"""Files of a run directory that must survive a crash at any moment.

Every file the trainer rewrites (config.json, summary.json, a trimmed metrics.jsonl) is written
to a temporary file in the same directory, flushed to disk and renamed over the old one, so a
kill leaves either the old file or the new one, never half of either. metrics.jsonl is only
ever appended to, one chunk of rows per write, and fsynced; a kill during an append can leave
at most one torn last line, which `read_metrics` skips and `trim_metrics` removes.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterable

CONFIG = "config.json"
METRICS = "metrics.jsonl"
SUMMARY = "summary.json"
TENSORBOARD = "tensorboard"


GLOB_CHARACTERS = "[]*?"


def path_problem(run_dir: Path) -> str | None:
    """Why checkpoints could not be written under `run_dir`, or None: the checkpointer finds
    the parts of a checkpoint it writes by a glob of its folder, so a path holding a glob
    character ([ ] * ?) gives checkpoints that cannot be read back."""
    bad = sorted({c for c in str(Path(run_dir).absolute()) if c in GLOB_CHARACTERS})
    if bad:
        return (f"run directory {run_dir}: its path holds {' '.join(bad)}, which the "
                f"checkpointer reads as glob patterns (its checkpoints could not be read "
                f"back); choose a path without {GLOB_CHARACTERS}")
    return None


def write_atomic(path: Path, text: str | bytes) -> None:
    """Replace `path` by `text` (str or bytes) in one rename; a crash leaves the old or the new
    file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb" if isinstance(text, bytes) else "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_json(path: Path, data) -> None:
    write_atomic(path, json.dumps(data, indent=2))


def read_metrics(path: Path) -> list[dict]:
    """Rows of metrics.jsonl; a torn line (a write cut off by a crash) is skipped."""
    path = Path(path)
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def trim_metrics(path: Path, upto: int) -> None:
    """Keep only rows of updates <= upto (and no torn line), so a resumed run neither repeats
    nor skips rows; atomic, so a kill while trimming loses nothing."""
    path = Path(path)
    if path.exists():
        rows = [r for r in read_metrics(path) if r["update"] <= upto]
        write_atomic(path, "".join(json.dumps(r) + "\n" for r in rows))


class MetricsLog:
    """Appends rows to metrics.jsonl, one write and one fsync per chunk of updates."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._file = open(self.path, "a")

    def append(self, rows: Iterable[dict]) -> None:
        self._file.write("".join(json.dumps(r) + "\n" for r in rows))
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        try:
            self._file.close()
        except OSError:  # the failed write was already reported; closing must not mask it
            pass


class TensorBoardLog:
    """The same rows as TensorBoard scalars (optional extra: tensorboardX), one run per seed
    under RUN_DIR/tensorboard/seed<S>/, tag = metric name, step = update. On resume, events
    past the resumed update are purged, so curves neither repeat nor fork."""

    def __init__(self, run_dir: Path, seeds: list[int], resumed_at: int):
        try:
            from tensorboardX import SummaryWriter
        except ImportError as err:
            raise ImportError("tensorboard=true needs the optional extra: "
                              "pip install 'jaxuav[tensorboard]'") from err
        root = Path(run_dir) / TENSORBOARD
        self._writers = {s: SummaryWriter(str(root / f"seed{s}"), purge_step=resumed_at + 1)
                         for s in seeds}

    def append(self, rows: Iterable[dict]) -> None:
        for row in rows:
            writer = self._writers[row["seed"]]
            for k, v in row.items():
                if k not in ("update", "seed"):
                    writer.add_scalar(k, v, global_step=row["update"])
        for writer in self._writers.values():
            writer.flush()

    def close(self) -> None:
        for writer in self._writers.values():
            writer.close()

