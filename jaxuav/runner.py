"""The host side of training: compiled chunks of updates, progress, metrics, checkpoints.

Run directory layout:
    config.json        the resolved config (what `--resume` and evaluation reload)
    metrics.jsonl      one row per update and seed
    checkpoints/<U>/   orbax checkpoints after U updates (the latest K are kept)
    damaged_checkpoints/<U>-<n>/  checkpoints found damaged, moved aside with a REASON.txt
    learning_curve.png return, success, crashes and coverage against env steps
    summary.json       final metrics, timings, and where everything is

Crash consistency: each chunk's metrics rows are appended (and fsynced) before its checkpoint
is saved, so after a kill at any moment metrics.jsonl holds at least the updates of the last
complete checkpoint; `--resume` restores that checkpoint and trims the rows past it, so every
update appears exactly once. At most one checkpoint interval of updates is recomputed.
"""

from __future__ import annotations

import importlib.util
import json
import math
import signal
import sys
import time
from collections import OrderedDict
from datetime import datetime
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import checkify

from jaxuav import checkpoint, rundir
from jaxuav.devices import Layout, device_count, is_primary, problems as device_problems
from jaxuav.config import PLACEMENT_KEYS, Config, ConfigError, from_dict, load, override
from jaxuav.mappo.trainer import RunnerState, Trainer, seed_keys

LOSS_KEYS = ("actor_loss", "value_loss", "entropy", "approx_kl", "grad_norm")


def seed_mode(config: Config) -> str:
    if config.seed_mode != "auto":
        return config.seed_mode
    # On CPU, one program over all seeds (vmap, or lax.map inside the program) was measured
    # slower in total than the seeds one after another (see benchmarks/RESULTS.md); GPUs gain
    # from vmap.
    return "vmap" if jax.default_backend() == "gpu" else "sequential"


class Chunk:
    """num_updates updates of every seed: RunnerState batched over seeds -> (state, metrics
    with leading axes (seeds, num_updates)). vmap and map compile one program over all seeds;
    sequential compiles the single-seed program once and runs it for each seed in turn."""

    def __init__(self, trainer: Trainer, mode: str, num_updates: int, state: RunnerState):
        def one(s):
            return trainer.run(s, num_updates)

        # On several devices (config.devices), inputs and outputs keep the state's layout.
        self.layout = Layout.of(trainer.config)

        self.debug = trainer.config.debug_checks
        if self.debug:  # every float op is checked; the first NaN/inf names its source line
            one = checkify.checkify(one, errors=checkify.float_checks)
        self.mode = mode
        if mode == "sequential":
            single = self._single(state, 0)
            self._fn = self._compile(one, single, env_axis=0)
        else:
            batched = jax.vmap(one) if mode == "vmap" else (lambda s: jax.lax.map(one, s))
            self._fn = self._compile(batched, state, env_axis=1)

    def _compile(self, fn, state: RunnerState, env_axis: int):
        if self.layout is None:
            return jax.jit(fn, donate_argnums=0).lower(state).compile()
        layout = self.layout.shardings(state, env_axis)
        return jax.jit(fn, donate_argnums=0, in_shardings=(layout,),
                       out_shardings=(layout, self.layout.replicated)).lower(state).compile()

    def _single(self, state: RunnerState, i: int) -> RunnerState:
        """Seed i of a state batched over seeds, on its layout."""
        single = _take_seed(state, i)
        return single if self.layout is None else self.layout.place(single, env_axis=0)

    def __call__(self, state: RunnerState):
        if self.mode != "sequential":
            return self._checked(self._fn(state))
        seeds = jax.tree.leaves(state)[0].shape[0]
        outs = [self._checked(self._fn(self._single(state, i))) for i in range(seeds)]
        return _stack_seeds(*outs)

    def _checked(self, out):
        if not self.debug:
            return out
        err, out = out
        message = err.get()
        if message:
            raise NonFiniteError(message.splitlines()[0])
        return out


# One program each (leaf by leaf, eagerly, they were hundreds of dispatches per chunk).
_take_seed = jax.jit(lambda tree, i: jax.tree.map(lambda x: x[i], tree))
_stack_seeds = jax.jit(lambda *trees: jax.tree.map(lambda *xs: jnp.stack(xs), *trees))

_COMPILED: OrderedDict[str, Any] = OrderedDict()  # least recently used first


def _compiled_once(config: Config, what: list, make: Callable[[], Any]) -> Any:
    """make(), once per process for every run whose config differs only in its seed (the
    seeds of an experiment grid): the programs never read config.seed, which enters through
    the state and the keys."""
    tree = config.to_dict()
    tree.pop("seed")
    key = json.dumps([tree, *what], sort_keys=True)
    if key in _COMPILED:
        _COMPILED.move_to_end(key)
    else:
        _COMPILED[key] = make()
        while len(_COMPILED) > 16:
            _COMPILED.popitem(last=False)
    return _COMPILED[key]


def compiled_chunk(trainer: Trainer, mode: str, num_updates: int, state: RunnerState) -> Chunk:
    """The Chunk of `trainer`'s config, compiled once per process (`_compiled_once`)."""
    return _compiled_once(trainer.config, ["chunk", mode, num_updates],
                          lambda: Chunk(trainer, mode, num_updates, state))


def initial_state(trainer: Trainer) -> RunnerState:
    """The fresh training state of every seed, (seeds, ...), on its layout; its program
    compiled once per process (`_compiled_once`)."""
    # Raw key data on the host: the same input on every process of a multi-process run.
    raw = np.asarray(jax.random.key_data(seed_keys(trainer.config)))
    layout = Layout.of(trainer.config)

    def init(raw_keys):
        return jax.vmap(trainer.init)(jax.random.wrap_key_data(raw_keys))

    def compile_init():
        if layout is None:
            return jax.jit(init).lower(raw).compile()
        shardings = layout.shardings(jax.eval_shape(init, raw), env_axis=1)
        return jax.jit(init, in_shardings=layout.replicated,
                       out_shardings=shardings).lower(raw).compile()

    return _compiled_once(trainer.config, ["init"], compile_init)(raw)


class NonFiniteError(RuntimeError):
    """A debug check found a NaN or inf inside the compiled step."""


class _Interrupt:
    """First SIGINT/SIGTERM: finish the current chunk, save, exit. Second: exit at once."""

    def __init__(self):
        self.requested = False
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:
            for sig, old in self._old.items():
                signal.signal(sig, old)
            raise KeyboardInterrupt
        self.requested = True
        print(f"\n{signal.Signals(signum).name}: finishing the current chunk, then saving "
              f"(press Ctrl-C again to quit at once; the last checkpoint stays intact)",
              file=sys.stderr, flush=True)

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


def _nonfinite(metrics: dict, state: RunnerState, first_update: int) -> str | None:
    for k in LOSS_KEYS:
        v = np.asarray(metrics[k])
        if not np.all(np.isfinite(v)):
            update = first_update + int(np.argmax(~np.isfinite(v).all(axis=0))) + 1
            return f"{k} became non-finite at update {update}"
    for path, leaf in jax.tree_util.tree_flatten_with_path(state.params)[0]:
        if not np.all(np.isfinite(np.asarray(leaf))):
            return f"parameter {jax.tree_util.keystr(path)} became non-finite"
    return None


def _rows(metrics: dict, first_update: int, config: Config, steps_per_s: float,
          elapsed: float) -> list[dict]:
    host = {k: np.asarray(v) for k, v in metrics.items()}  # (seeds, updates)
    seeds, updates = next(iter(host.values())).shape[:2]
    rows = []
    for u in range(updates):
        for s in range(seeds):
            update = first_update + u + 1
            row = {"update": update, "seed": config.seed + s,
                   "env_steps": update * config.env_steps_per_update}
            row.update({k: float(v[s, u]) for k, v in host.items()})
            row.update(steps_per_s=steps_per_s, time_s=elapsed)
            rows.append(row)
    return rows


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
        max_updates: int | None = None, learning_curve: bool = True) -> int:
    """Train `config` in `run_dir` to completion (or until interrupted, or until
    `max_updates` more updates are done, e.g. to fit a time slot: then it saves and exits 0).
    learning_curve=False leaves out learning_curve.png (a grid of many runs draws its own).

    Returns 0 when done or stopped as asked, 3 when training went non-finite, 4 when a
    checkpoint or metrics write failed, 130 when interrupted; raises ConfigError or
    CheckpointError (exit code 2 at the CLI) for input it cannot use. In every case the last
    checkpoint written is complete and `--resume` continues from it.
    """
    session = TrainingRun(config, Path(run_dir))
    try:
        session.open(resume)
        code = session.train(max_updates, progress)
    finally:
        session.close()
    if code == 0 and session.done_updates == config.num_updates:
        if is_primary():
            _finish(session.run_dir, config, session.elapsed, session.compile_s,
                    learning_curve)
    elif code == 0:
        print(f"stopped after {session.done_updates}/{config.num_updates} updates as asked; "
              f"continue with:\n  python -m jaxuav.train --resume {session.run_dir}")
    return code


class TrainingRun:
    """One run directory being trained: its config, checkpoints, metrics log and state."""

    def __init__(self, config: Config, run_dir: Path):
        self.config, self.run_dir = config, run_dir
        self.trainer = Trainer(config)
        problems = [f"env: {p}" for p in
                    self.trainer.raw_env.check_params(self.trainer.env_params)]
        problems += device_problems(config)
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
        state = initial_state(self.trainer)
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
        print(f"training {config.num_seeds} seed(s) x {total} updates "
              f"({total * config.env_steps_per_update:,} env steps per seed), "
              f"{config.env.num_uavs} UAVs, critic={config.critic}, "
              f"rnn={config.rnn}/{config.cell}, "
              f"{'weights conditioned' if config.weights == 'conditioned' else 'fixed weights'}"
              f", seeds by {self.mode} on {device_count(config)} "
              f"{jax.devices()[0].platform} device(s){_processes()}; run dir {self.run_dir}",
              flush=True)
        bar = _progress(total, self.done_updates, progress and is_primary())
        start = time.perf_counter()
        chunks: dict[int, Chunk] = {}
        code = 0
        try:
            with _Interrupt() as interrupt:
                while self.done_updates < stop_at:
                    n = min(config.updates_per_chunk, stop_at - self.done_updates)
                    if n not in chunks:
                        t0 = time.perf_counter()
                        chunks[n] = compiled_chunk(self.trainer, self.mode, n, self.state)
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
                        _advance(bar, n, metrics, steps_per_s,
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
            new_state, metrics = chunk(self.state)
            metrics = jax.device_get(metrics)
            problem = _nonfinite(metrics, new_state, self.done_updates)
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
        rows = _rows(metrics, self.done_updates, self.config, steps_per_s, elapsed)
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
            checkpoint.save(self.mgr, step, self.state, self.config_dict)
        except Exception as err:  # OSError, or orbax's wrapping of it from its writer thread
            raise WriteError(f"could not write checkpoint {step} to "
                             f"{checkpoint.step_dir(self.mgr, step)}: "
                             f"{type(err).__name__}: {err}") from err
        self.last_saved = step


def _processes() -> str:
    """", process I of P" in a multi-process run, else ""."""
    p = jax.process_count()
    return f", process {jax.process_index()} of {p}" if p > 1 else ""


def _progress(total: int, initial: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, initial=initial, unit="upd", dynamic_ncols=True)


def _advance(bar, n: int, metrics: dict, steps_per_s: float, env_steps: int) -> None:
    last = {k: float(np.mean(np.asarray(v)[:, -1])) for k, v in metrics.items()}
    text = (f"{env_steps / 1e6:.2f}M steps, ret {last['return']:+.2f} "
            f"succ {last['success_rate']:.0%} "
            f"crash {last['crash_rate']:.0%} cov {last['coverage']:.0%} "
            f"{steps_per_s:,.0f} steps/s")
    if bar is None:
        print(text, flush=True)
        return
    bar.set_postfix_str(text, refresh=False)
    bar.update(n)


def _finish(run_dir: Path, config: Config, elapsed: float, compile_s: float,
            learning_curve: bool = True) -> None:
    from jaxuav.learning_curve import plot_learning_curve

    rows = rundir.read_metrics(run_dir / rundir.METRICS)
    last_updates = max(1, math.ceil(0.05 * config.num_updates))
    final = [r for r in rows if r["update"] > config.num_updates - last_updates]
    keys = ["return", "success_rate", "team_success", "crash_rate", "coverage",
            "episode_length", "r_time", "r_safety", "r_coverage"]
    summary = {
        "updates": config.num_updates,
        "env_steps_per_seed": config.num_updates * config.env_steps_per_update,
        "num_seeds": config.num_seeds,
        "wall_time_s": elapsed,
        "compile_s": compile_s,
        "final": {k: float(np.mean([r[k] for r in final])) for k in keys},
        "final_window_updates": last_updates,
        "mean_steps_per_s": float(np.mean([r["steps_per_s"] for r in rows])),
        "jax": jax.__version__,  # results differ between releases by float rounding, or worse
    }
    rundir.write_json(run_dir / rundir.SUMMARY, summary)
    if learning_curve:
        plot_learning_curve(rows, run_dir / "learning_curve.png")
    f = summary["final"]
    print(f"done in {elapsed:.0f} s ({compile_s:.0f} s compiling). Final (last {last_updates} updates): return "
          f"{f['return']:+.3f}, UAVs at target {f['success_rate']:.1%}, crashed "
          f"{f['crash_rate']:.1%}, coverage {f['coverage']:.1%}. Run dir: {run_dir}")
