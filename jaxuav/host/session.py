"""One training run in its run directory: open (fresh, or resumed from the latest good
checkpoint), train chunk by chunk, close. `run(config, run_dir)` is the whole lifecycle.

Run directory layout:
    config.json        the resolved config (what `--resume` and evaluation reload)
    metrics.jsonl      one row per update and seed
    checkpoints/<U>/   orbax checkpoints after U updates (the latest K are kept)
    damaged_checkpoints/<U>-<n>/  checkpoints found damaged, moved aside with a REASON.txt
    learning_curve.png the env's metrics against env steps
    summary.json       final metrics, timings, and where everything is

Crash consistency: each chunk's metrics rows are appended (and fsynced) before its checkpoint
is saved, so after a kill at any moment metrics.jsonl holds at least the updates of the last
complete checkpoint; `--resume` restores that checkpoint and trims the rows past it, so every
update appears exactly once. At most one checkpoint interval of updates is recomputed.
"""

from __future__ import annotations

import importlib.util
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import jax

from jaxuav import checkpoint, rundir
from jaxuav.algorithms import make_algorithm
from jaxuav.config import (PLACEMENT_KEYS, Config, ConfigError, from_dict, load, override)
from jaxuav.devices import device_count, is_primary, problems as device_problems
from jaxuav.host import report
from jaxuav.host.compiled import (Chunk, CompileCache, NonFiniteError, initial_state,
                                  seed_mode, traced_config)
from jaxuav.host.interrupt import Interrupt

EXIT_BAD_INPUT = 2  # a config, run directory or checkpoint that cannot be used
EXIT_NON_FINITE = 3
EXIT_WRITE_FAILED = 4
EXIT_INTERRUPTED = 130


class WriteError(RuntimeError):
    """A checkpoint or the metrics could not be written (disk full, permissions, ...)."""


def run_training(config_path: str | None, overrides: list[str], out: str | None = None,
                 resume: str | None = None, progress: bool = True,
                 max_updates: int | None = None) -> int:
    """The CLI's entry: a new run from a config file and overrides, or `--resume RUN_DIR`
    with the run's own config; returns the exit code (see `run`)."""
    if resume:
        keys = sorted({o.split("=", 1)[0] for o in overrides} - set(PLACEMENT_KEYS))
        if keys or config_path:
            raise ConfigError([f"--resume: a resumed run keeps its own config; drop "
                               f"{'--config' if config_path else ', '.join(keys)} (only "
                               f"{', '.join(PLACEMENT_KEYS)} may change on resume)"])
        run_dir = Path(resume)
        if not (run_dir / rundir.CONFIG).exists():
            raise ConfigError([f"--resume: nothing to resume yet: {run_dir} has no "
                               f"{rundir.CONFIG} (the run stopped before it began, or this is "
                               f"not a run directory); start the run again instead"])
        config = override(from_dict(checkpoint.saved_config(run_dir)), overrides)
    else:
        config = load(config_path, overrides)
        run_dir = Path(out or Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S"))
    return run(config, run_dir, resume=bool(resume), progress=progress,
               max_updates=max_updates)


def run(config: Config, run_dir: str | Path, resume: bool = False, progress: bool = True,
        max_updates: int | None = None, learning_curve: bool = True,
        cache: CompileCache | None = None) -> int:
    """Train `config` in `run_dir` (see `train`); returns the exit code."""
    return train(config, run_dir, resume, progress, max_updates, learning_curve, cache).code


@dataclass(frozen=True)
class Trained:
    """What `train` leaves: its exit code, and the run's state after its last update done
    (the very arrays of its last checkpoint when the code is 0), of every seed."""
    code: int
    state: Any
    updates: int  # updates done
    algorithm: Any  # the Algorithm that trained it (built from the config without its seed)


def train(config: Config, run_dir: str | Path, resume: bool = False, progress: bool = True,
          max_updates: int | None = None, learning_curve: bool = True,
          cache: CompileCache | None = None) -> Trained:
    """Train `config` in `run_dir` to completion (or until interrupted, or until
    `max_updates` more updates are done, e.g. to fit a time slot: then it saves and exits 0).
    learning_curve=False leaves out learning_curve.png (a grid of many runs draws its own).
    cache: compiled programs shared with other runs (an experiment grid passes one of its
    own); default: the process's (a run resumed, or trained again with only its seed
    changed, in the same process reuses the programs instead of tracing them again).

    Its code is 0 when done or stopped as asked, 3 when training went non-finite, 4 when a
    checkpoint or metrics write failed, 130 when interrupted; raises ConfigError or
    CheckpointError (exit code 2 at the CLI) for input it cannot use. In every case the last
    checkpoint written is complete and `--resume` continues from it.
    """
    problem = rundir.path_problem(Path(run_dir))
    if problem:
        raise ConfigError([problem])
    session = TrainingRun(config, Path(run_dir), cache)
    try:
        session.open(resume)
        code = session.train(max_updates, progress)
    finally:
        session.close()
    if code == 0 and session.done_updates == config.num_updates:
        if is_primary():
            report.finish(session.run_dir, config, session.algorithm.raw_env, session.elapsed,
                          session.compile_s, learning_curve)
    elif code == 0:
        print(f"stopped after {session.done_updates}/{config.num_updates} updates as asked; "
              f"continue with:\n  python -m jaxuav.train --resume {session.run_dir}")
    return Trained(code, session.state, session.done_updates, session.algorithm)


# The programs of the runs in this process that were given no cache of their own.
PROCESS_PROGRAMS = CompileCache(size=32)


class TrainingRun:
    """One run directory being trained: its config, checkpoints, metrics log and state."""

    def __init__(self, config: Config, run_dir: Path, cache: CompileCache | None = None):
        self.config, self.run_dir = config, run_dir
        self.cache = PROCESS_PROGRAMS if cache is None else cache
        # Built from the config without its seed: nothing compiled can read the seed, so the
        # cache may share programs between the seeds of a grid.
        self.algorithm = make_algorithm(traced_config(config))
        problems = device_problems(config)
        if config.tensorboard and importlib.util.find_spec("tensorboardX") is None:
            problems.append("tensorboard: true needs tensorboardX; "
                            "pip install 'jaxuav[tensorboard]'")
        if problems:
            raise ConfigError(problems)
        self.config_dict = config.to_dict()
        self.metrics_path = run_dir / rundir.METRICS
        self.mode = seed_mode(config)
        self.mgr = None
        self.log = self.tensorboard = None
        self.done_updates = self.last_saved = 0
        self.elapsed = self.compile_s = 0.0

    # ------------------------------------------------------------------------------- start
    def open(self, resume: bool) -> None:
        """Fresh state, or the latest good checkpoint's; trims metrics.jsonl to match."""
        run_dir = self.run_dir
        if not resume and (run_dir / "checkpoints").is_dir() and any(
                p.name.isdigit() for p in (run_dir / "checkpoints").iterdir()):
            raise ConfigError([f"--out: {run_dir} already holds a run with checkpoints; "
                               f"continue it with `python -m jaxuav.train --resume {run_dir}` "
                               f"or choose another directory"])
        run_dir.mkdir(parents=True, exist_ok=True)
        primary = is_primary()  # only process 0 of a multi-process run writes files
        if primary and (not resume or checkpoint.saved_config(run_dir) != self.config_dict):
            # A resumed run keeps its config but for a new placement, which later resumes
            # keep too.
            rundir.write_json(run_dir / rundir.CONFIG, self.config_dict)
        self.mgr = checkpoint.manager(run_dir, self.config.keep_checkpoints)
        state = initial_state(self.cache, self.algorithm, self.config)
        damaged = run_dir / checkpoint.DAMAGED_DIR
        if resume and self.mgr.all_steps():
            try:
                state, self.done_updates = checkpoint.load_latest(
                    self.mgr, lambda step: checkpoint.restore(self.mgr, step, state,
                                                              self.config_dict),
                    set_aside_damaged=True)
            except checkpoint.CheckpointError as err:
                if self.mgr.all_steps():  # readable but foreign: nothing was moved
                    raise
                raise checkpoint.CheckpointError(
                    f"{err}\nEvery checkpoint was damaged; all are kept in {damaged}. "
                    f"`--resume` again restarts the run from update 0 with its saved "
                    f"config.") from err
            print(f"resumed {run_dir} at update {self.done_updates}/{self.config.num_updates}")
        elif resume:
            aside = f" (damaged ones are kept in {damaged})" if damaged.is_dir() else ""
            print(f"no checkpoint in {run_dir}{aside}: starting it from update 0 with its "
                  f"saved config")
        self.state = state
        self.last_saved = self.done_updates
        if not primary:
            return
        rundir.trim_metrics(self.metrics_path, self.done_updates)
        self.log = rundir.MetricsLog(self.metrics_path)
        if self.config.tensorboard:
            seeds = [self.config.seed + i for i in range(self.config.num_seeds)]
            self.tensorboard = rundir.TensorBoardLog(run_dir, seeds, self.done_updates)

    def close(self) -> None:
        for log in (self.log, self.tensorboard):
            if log is not None:
                log.close()
        if self.mgr is not None:
            try:
                self.mgr.close()
            except Exception as err:  # a failed save may surface again here; already reported
                checkpoint.warn(f"closing the checkpoint manager: {err}")

    # ------------------------------------------------------------------------------- train
    def train(self, max_updates: int | None, progress: bool) -> int:
        config, total = self.config, self.config.num_updates
        stop_at = total if max_updates is None else min(total, self.done_updates + max_updates)
        env = self.algorithm.raw_env
        print(f"training {config.num_seeds} seed(s) x {total} updates "
              f"({total * config.env_steps_per_update:,} env steps per seed), "
              f"{config.env.id} with {env.num_agents} agents, {self.algorithm.describe()}"
              f", seeds by {self.mode} on {device_count(config)} "
              f"{jax.devices()[0].platform} device(s){_processes()}; run dir {self.run_dir}",
              flush=True)
        bar = report.progress_bar(total, self.done_updates, progress and is_primary())
        keys = report.panels(env)
        start = time.perf_counter()
        chunks: dict[int, Chunk] = {}
        mode = self.mode
        code = 0
        try:
            with Interrupt() as interrupt:
                while self.done_updates < stop_at:
                    n = min(config.updates_per_chunk, stop_at - self.done_updates)
                    if n not in chunks:
                        t0 = time.perf_counter()
                        chunks[n] = self.cache.get(
                            self.algorithm, ["chunk", mode, n, config.num_seeds],
                            lambda: Chunk(self.algorithm, mode, n, self.state))
                        self.compile_s += time.perf_counter() - t0
                    problem, metrics, steps_per_s = self._run_chunk(chunks[n], n)
                    if problem:
                        print(f"\nstopped: {problem}. The last good checkpoint (update "
                              f"{self.last_saved}) is kept. Training is deterministic, so "
                              f"resuming would meet the same numbers: start a new run with a "
                              f"lower lr or other reward weights.", file=sys.stderr)
                        code = EXIT_NON_FINITE
                        break
                    self._log(metrics, n, steps_per_s, time.perf_counter() - start)
                    self.done_updates += n
                    if is_primary():
                        report.advance(bar, n, metrics, keys, steps_per_s,
                                       self.done_updates * config.env_steps_per_update)
                    every = config.checkpoint_every
                    if self.done_updates // every > self.last_saved // every \
                            or self.done_updates == stop_at or interrupt.requested:
                        self._save()
                    if interrupt.requested and self.done_updates < total:
                        print(f"\ninterrupted at update {self.done_updates}/{total}; "
                              f"checkpoint saved. Resume with:\n"
                              f"  python -m jaxuav.train --resume {self.run_dir}",
                              file=sys.stderr)
                        code = EXIT_INTERRUPTED
                        break
        except WriteError as err:
            saved = (f"update {self.last_saved} in "
                     f"{checkpoint.step_dir(self.mgr, self.last_saved)}"
                     if self.last_saved else "none yet (a resume starts from update 0)")
            print(f"\nerror: {err}\nThe last good checkpoint: {saved}; {self.metrics_path} "
                  f"is trimmed to it on resume. Fix the cause, then:\n"
                  f"  python -m jaxuav.train --resume {self.run_dir}", file=sys.stderr)
            code = EXIT_WRITE_FAILED
        finally:
            if bar is not None:
                bar.close()
        self.elapsed = time.perf_counter() - start
        return code

    def _run_chunk(self, chunk: Chunk, n: int):
        """Run one compiled chunk; (problem or None, host metrics, env steps per second)."""
        t0 = time.perf_counter()
        try:
            new_state, metrics = chunk(self.state, self.algorithm.env_params)
            metrics = jax.device_get(metrics)
            problem = report.nonfinite(metrics, new_state.params, self.algorithm.loss_keys,
                                       self.done_updates)
        except NonFiniteError as err:
            return (f"debug check in updates {self.done_updates + 1}-{self.done_updates + n}: "
                    f"{err}"), None, 0.0
        dt = time.perf_counter() - t0
        if not problem:
            self.state = new_state
        steps = n * self.config.env_steps_per_update * self.config.num_seeds
        return problem, metrics, steps / dt

    def _log(self, metrics: dict, n: int, steps_per_s: float, elapsed: float) -> None:
        if self.log is None:  # not process 0
            return
        rows = report.rows(metrics, self.done_updates, self.config, steps_per_s, elapsed)
        try:
            self.log.append(rows)
            if self.tensorboard is not None:
                self.tensorboard.append(rows)
        except OSError as err:
            raise WriteError(f"could not append updates {self.done_updates + 1}-"
                             f"{self.done_updates + n} to {self.metrics_path}: {err}") from err

    def _save(self) -> None:
        step = self.done_updates
        try:
            checkpoint.save(self.mgr, step, self.state, self.config_dict,
                            {"actor_spec": self.algorithm.actor_spec().to_dict()})
        except Exception as err:  # OSError, or orbax's wrapping of it from its writer thread
            raise WriteError(f"could not write checkpoint {step} to "
                             f"{checkpoint.step_dir(self.mgr, step)}: "
                             f"{type(err).__name__}: {err}") from err
        self.last_saved = step


def _normalised(saved: dict) -> dict:
    """A config saved with a checkpoint, in the form this version writes (None if it cannot
    be read as a config at all)."""
    try:
        return from_dict(saved).to_dict()
    except ConfigError:
        return saved


def _processes() -> str:
    """", process I of P" in a multi-process run, else ""."""
    p = jax.process_count()
    return f", process {jax.process_index()} of {p}" if p > 1 else ""
