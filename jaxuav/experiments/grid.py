"""A resumable grid of cells: each finished cell is kept on disk the moment it is done.

Layout of a results folder (`--out`, default runs/experiments):
    cells/<cell>/cell.json     a finished cell: its spec (what defines it) and its result
    cells/<cell>/policy.msgpack a training cell's final policy (`Policy.from_file`)
    cells/<cell>/run/          a training cell's run directory (checkpoints, metrics.jsonl);
                               needed only until the cell is finished
    cells/<cell>/.lock         held while a process works on the cell
    <experiment>/manifest.json the experiment's settings (version, quick, steps, episodes)

Cells are shared between experiments: a cell's name is derived from what defines it (for a
training cell, the config keys that differ from the base config, and the seed), so
`rnn-placement`'s LSTM-in-both cell at 4 UAVs is `ctde-vs-independent`'s centralised cell at 4
UAVs, trained once.

A rerun skips finished cells and resumes an interrupted training cell from its latest
checkpoint (never restarting it, never counting half of it); a cell.json that cannot be read,
or lacks its result, is reported and the cell is run again. A cell.json whose spec differs
from the one asked for (another version of an experiment, another config) is refused with
what differs, never silently mixed. Several processes may work on one folder at once: each
takes a cell's lock first and skips cells another live process holds.
"""

from __future__ import annotations

import functools
import json
import os
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from jaxuav import rundir
from jaxuav.jax_release import installed_versions

CELL_FILE = "cell.json"


class GridError(RuntimeError):
    """A results folder that cannot be used as asked (mismatched spec or settings)."""


@dataclass(frozen=True)
class Cell:
    """One unit of work. spec: JSON-native, everything that defines the cell's result;
    cost: relative expected cost (for the time-left estimate); run: spec, cell dir -> result
    (a JSON-native dict); keeps: files the finished cell leaves beside its record (a record
    without them is incomplete)."""

    name: str
    spec: dict
    run: Callable[[dict, Path], dict] = field(compare=False, repr=False)
    cost: float = 1.0
    keeps: tuple[str, ...] = ()


def differences(a, b, prefix: str = "") -> list[str]:
    """Dotted keys where two JSON-native trees differ, e.g. ['config.lr: 0.001 != 0.0003']."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            key = f"{prefix}{k}"
            if k not in a or k not in b:
                out.append(f"{key}: only in {'the folder' if k in a else 'this run'}")
            else:
                out += differences(a[k], b[k], key + ".")
        return out
    return [] if a == b else [f"{prefix.rstrip('.')}: {a!r} (folder) != {b!r} (asked)"]


class Store:
    """The cells of one results folder. upgrade: maps a spec (or settings) read from the folder
    to the form the current code writes (e.g. config keys added since, at their defaults), so
    that only real differences refuse a folder."""

    def __init__(self, root: str | Path, upgrade: Callable[[dict], dict] = lambda spec: spec):
        self.root = Path(root)
        self.upgrade = upgrade

    def cell_dir(self, name: str) -> Path:
        return self.root / "cells" / name

    def read(self, cell: Cell) -> dict | None:
        """The finished record of `cell`, None if not finished (or corrupted: reported, moved
        aside and run again). Raises GridError if it was made with another spec."""
        path = self.cell_dir(cell.name) / CELL_FILE
        if not path.exists():
            return None
        try:
            record = json.loads(path.read_text())
            problem = None if isinstance(record, dict) and "result" in record \
                and "spec" in record else "it has no spec or result"
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            problem = f"it is not valid JSON ({err})"
        lost = [f for f in cell.keeps if not (path.parent / f).exists()]
        if problem or lost:
            aside = path.with_name(f"{CELL_FILE}.{'incomplete' if lost else 'corrupted'}-"
                                   f"{int(time.time())}")
            os.replace(path, aside)
            why = f"is corrupted ({problem})" if problem else \
                f"is incomplete ({', '.join(lost)} missing)"
            print(f"cell {cell.name}: {path} {why}; kept as {aside.name}, the cell runs again",
                  flush=True)
            return None
        diff = differences(self.upgrade(record["spec"]), cell.spec)
        if diff:
            raise GridError(f"cell {cell.name} in {self.root} was made by another version or "
                            f"config of this experiment; it differs in: {'; '.join(diff[:8])}. "
                            f"Use another --out, or remove {path.parent} to redo it.")
        return record

    def check_manifest(self, experiment: str, settings: dict) -> None:
        """Refuse a folder whose experiment was run with other settings; else record them."""
        path = self.root / experiment / "manifest.json"
        if path.exists():
            diff = differences(self.upgrade(json.loads(path.read_text())), settings)
            if diff:
                raise GridError(f"{self.root} holds results of {experiment} made with other "
                                f"settings: {'; '.join(diff)}. Use another --out (or the same "
                                f"settings).")
            return
        path.parent.mkdir(parents=True, exist_ok=True)
        rundir.write_json(path, settings)

    def run(self, cell: Cell) -> dict | None:
        """Run `cell` under its lock and keep its record; None if another process holds it."""
        cell_dir = self.cell_dir(cell.name)
        cell_dir.mkdir(parents=True, exist_ok=True)
        lock = cell_dir / ".lock"
        if not _acquire(lock):
            return None
        try:
            record = self.read(cell)  # finished by another process meanwhile?
            if record is None:
                t0 = time.perf_counter()
                result = cell.run(cell.spec, cell_dir)
                record = {"name": cell.name, "spec": cell.spec, "result": result,
                          "wall_s": time.perf_counter() - t0, "host": socket.gethostname(),
                          "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                          "jax": installed_versions()["jax"]}
                rundir.write_json(cell_dir / CELL_FILE, record)
            return record
        finally:
            lock.unlink(missing_ok=True)


def _acquire(lock: Path) -> bool:
    """Take the lock file (pid@host); a stale lock of a dead process on this host is taken
    over."""
    me = f"{os.getpid()}@{socket.gethostname()}"
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            owner = lock.read_text().strip() if lock.exists() else ""
            pid, _, host = owner.partition("@")
            if host == socket.gethostname() and pid.isdigit() and not _alive(int(pid)):
                lock.unlink(missing_ok=True)
                continue
            return False
        with os.fdopen(fd, "w") as f:
            f.write(me)
        return True
    return False


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def read_finished(store: Store, cells: Callable[[dict], list[Cell]],
                  records: dict | None = None) -> dict[str, dict]:
    """{name: record} of the finished cells, including those that appear once others are."""
    records = dict(records or {})
    while True:
        new = {c.name: r for c in cells(records) if c.name not in records
               and (r := store.read(c)) is not None}
        if not new:
            return records
        records.update(new)


def _time_left(left: list[Cell], taken: dict[str, list[float]]) -> float:
    """Seconds the cells left should take: each at the mean rate (seconds per unit of cost)
    of the cells of its kind run so far, or of all cells if none of its kind has run."""
    every = [r for rates in taken.values() for r in rates]
    overall = sum(every) / len(every)
    return sum(x.cost * (sum(taken[k]) / len(taken[k]) if (k := x.spec.get("kind", ""))
                         in taken else overall) for x in left)


def run_all(store: Store, cells: Callable[[dict], list[Cell]],
            log: Callable[[str], None] = functools.partial(print, flush=True),
            pool=None) -> dict[str, dict]:
    """Run every cell not yet finished; {name: record} of every finished cell.

    cells(records) gives the cells to run given the finished records so far, so cells that
    depend on others' results (e.g. the best placement) appear once those exist. Progress:
    cells done / total and the time left, estimated from the cost of the cells run so far.
    pool: None runs the cells here, one after another; a pool (`cluster.RayCells`) is given
    every cell that can run now, and runs them side by side.
    """
    records = read_finished(store, cells)
    log(f"{len(records)}/{len(cells(records))} cells finished already")
    taken: dict[str, list[float]] = {}  # kind -> seconds per cell run now, per unit of cost
    busy: set[str] = set()  # held by another process
    running: dict = {}  # pool task -> cell
    while True:
        records.update(read_finished(store, cells, records))
        started = {c.name for c in running.values()}
        pending = [c for c in cells(records)
                   if c.name not in records and c.name not in busy and c.name not in started]
        if pool is None and pending:
            c, t0 = pending[0], time.perf_counter()
            record = store.run(c)
        elif pool is not None and (pending or running):
            for c in pending:
                running[pool.submit(store, c)] = c
            task, record = pool.wait(list(running))
            c = running.pop(task)
        else:
            break
        if record is None:
            log(f"cell {c.name}: another process is working on it; skipped")
            busy.add(c.name)
            continue
        records[c.name] = record
        seconds = time.perf_counter() - t0 if pool is None else record["wall_s"]
        taken.setdefault(c.spec.get("kind", ""), []).append(seconds / c.cost)
        total = cells(records)
        left = [x for x in total if x.name not in records and x.name not in busy]
        done = sum(x.name in records for x in total)
        # With a pool the cells in flight share its workers: a rough estimate divides by them.
        in_flight = f" ({len(running)} in flight)" if running else ""
        log(f"[{done}/{len(total)}] {c.name}: {seconds:.0f} s; about "
            f"{_time_left(left, taken) / 60 / max(1, len(running)):.0f} min left{in_flight}")
    return records
