"""The host side of training: compiled chunks of updates, progress, metrics, checkpoints.

Run directory layout:
    config.json        the resolved config (what `--resume` and evaluation reload)
    metrics.jsonl      one row per update and seed
    checkpoints/<U>/   orbax checkpoints after U updates (the latest K are kept)
    learning_curve.png return, success, crashes and coverage against env steps
    summary.json       final metrics, timings, and where everything is
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from datetime import datetime
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import checkify

from jaxuav import checkpoint
from jaxuav.config import Config, ConfigError, from_dict, load
from jaxuav.train import RunnerState, Trainer

LOSS_KEYS = ("actor_loss", "value_loss", "entropy", "approx_kl", "grad_norm")
# Test-only fault injection: after this many updates the parameters are poisoned with NaN, as
# a numerical blow-up inside the compiled step would, to exercise the non-finite stop.
FAULT_ENV = "JAXUAV_TEST_NAN_AFTER_UPDATE"


def seed_keys(config: Config) -> jax.Array:
    """One key per seed; seed s is the same run whether trained alone or with others."""
    return jnp.stack([jax.random.key(config.seed + i) for i in range(config.num_seeds)])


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

        self.debug = trainer.config.debug_checks
        if self.debug:  # every float op is checked; the first NaN/inf names its source line
            one = checkify.checkify(one, errors=checkify.float_checks)
        self.mode = mode
        if mode == "sequential":
            single = jax.tree.map(lambda x: x[0], state)
            self._fn = jax.jit(one, donate_argnums=0).lower(single).compile()
        else:
            batched = jax.vmap(one) if mode == "vmap" else (lambda s: jax.lax.map(one, s))
            self._fn = jax.jit(batched, donate_argnums=0).lower(state).compile()

    def __call__(self, state: RunnerState):
        if self.mode != "sequential":
            return self._checked(self._fn(state))
        seeds = jax.tree.leaves(state)[0].shape[0]
        outs = [self._checked(self._fn(jax.tree.map(lambda x: x[i], state)))
                for i in range(seeds)]
        return jax.tree.map(lambda *xs: jnp.stack(xs), *outs)

    def _checked(self, out):
        if not self.debug:
            return out
        err, out = out
        message = err.get()
        if message:
            raise NonFiniteError(message.splitlines()[0])
        return out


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


def run_training(config_path: str | None, overrides: list[str], out: str | None = None,
                 resume: str | None = None, progress: bool = True,
                 max_updates: int | None = None) -> int:
    """Train to completion (or until interrupted, or until `max_updates` more updates are
    done, e.g. to fit a time slot: then it saves and exits 0); returns the exit code."""
    if resume:
        run_dir = Path(resume)
        if not (run_dir / "config.json").exists():
            raise ConfigError([f"--resume: {run_dir} is not a run directory (no config.json)"])
        if overrides or config_path:
            raise ConfigError(["--resume: a resumed run keeps its own config; "
                               "drop --config and key=value overrides"])
        config = from_dict(checkpoint.saved_config(run_dir))
    else:
        config = load(config_path, overrides)
        run_dir = Path(out or Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S"))
    trainer = Trainer(config)
    problems = trainer.raw_env.check_params(trainer.env_params)
    if problems:
        raise ConfigError([f"env: {p}" for p in problems])
    run_dir.mkdir(parents=True, exist_ok=True)
    config_dict = config.to_dict()
    (run_dir / "config.json").write_text(json.dumps(config_dict, indent=2))

    mode = seed_mode(config)
    mgr = checkpoint.manager(run_dir, config.keep_checkpoints)
    state = jax.jit(jax.vmap(trainer.init))(seed_keys(config))
    done_updates = 0
    metrics_path = run_dir / "metrics.jsonl"
    if resume:
        state, done_updates = _restore_latest(mgr, state, config_dict)
        _truncate_metrics(metrics_path, done_updates)
        print(f"resumed {run_dir} at update {done_updates}/{config.num_updates}")
    elif metrics_path.exists():
        metrics_path.unlink()

    total = config.num_updates
    stop_at = total if max_updates is None else min(total, done_updates + max_updates)
    chunk = config.updates_per_chunk
    chunks = {}
    print(f"training {config.num_seeds} seed(s) x {total} updates "
          f"({total * config.env_steps_per_update:,} env steps per seed), "
          f"{config.env.num_uavs} UAVs, critic={config.critic}, rnn={config.rnn}/{config.cell}, "
          f"seeds by {mode} on {jax.devices()[0].platform}; run dir {run_dir}", flush=True)
    bar = _progress(total, done_updates, progress)
    start = time.perf_counter()
    last_saved = done_updates
    compile_s = 0.0
    code = 0
    with _Interrupt() as interrupt, metrics_path.open("a") as log:
        while done_updates < stop_at:
            n = min(chunk, stop_at - done_updates)
            if os.environ.get(FAULT_ENV) and done_updates >= int(os.environ[FAULT_ENV]):
                state = state.replace(params=jax.tree.map(lambda x: x * jnp.nan, state.params))
            if n not in chunks:
                t0 = time.perf_counter()
                chunks[n] = Chunk(trainer, mode, n, state)
                compile_s += time.perf_counter() - t0
            t0 = time.perf_counter()
            try:
                new_state, metrics = chunks[n](state)
                metrics = jax.device_get(metrics)
                problem = _nonfinite(metrics, new_state, done_updates)
            except NonFiniteError as err:
                problem = f"debug check in updates {done_updates + 1}-{done_updates + n}: {err}"
            dt = time.perf_counter() - t0
            if problem:
                print(f"\nstopped: {problem}. The last good checkpoint (update {last_saved}) "
                      f"is kept; lower lr or check the reward weights, then resume or restart.",
                      file=sys.stderr)
                code = 3
                break
            state = new_state
            steps_per_s = n * config.env_steps_per_update * config.num_seeds / dt
            for row in _rows(metrics, done_updates, config, steps_per_s,
                             time.perf_counter() - start):
                log.write(json.dumps(row) + "\n")
            log.flush()
            done_updates += n
            _advance(bar, n, metrics, steps_per_s, done_updates * config.env_steps_per_update)
            if done_updates // config.checkpoint_every > last_saved // config.checkpoint_every \
                    or done_updates == stop_at or interrupt.requested:
                checkpoint.save(mgr, done_updates, state, config_dict)
                last_saved = done_updates
            if interrupt.requested and done_updates < total:
                print(f"\ninterrupted at update {done_updates}/{total}; checkpoint saved. "
                      f"Resume with:\n  python -m jaxuav.train --resume {run_dir}",
                      file=sys.stderr)
                code = 130
                break
    if bar is not None:
        bar.close()
    mgr.close()
    if code == 0 and done_updates == total:
        _finish(run_dir, config, time.perf_counter() - start, compile_s)
    elif code == 0:
        print(f"stopped after {done_updates}/{total} updates as asked; continue with:\n"
              f"  python -m jaxuav.train --resume {run_dir}")
    return code


def _restore_latest(mgr, template: RunnerState, config_dict: dict):
    """Latest checkpoint that restores cleanly; earlier ones are tried if the latest is bad."""
    steps = sorted(mgr.all_steps(), reverse=True)
    if not steps:
        raise checkpoint.CheckpointError("no checkpoint to resume from in this run directory")
    errors = []
    for step in steps:
        try:
            checkpoint.check_complete(mgr, step)
            return checkpoint.restore(mgr, step, template, config_dict), step
        except checkpoint.CheckpointError as err:
            errors.append(str(err))
            print(f"warning: {err}; trying an earlier checkpoint", file=sys.stderr)
    raise checkpoint.CheckpointError("no usable checkpoint:\n  " + "\n  ".join(errors))


def _truncate_metrics(path: Path, upto: int) -> None:
    """Keep only rows of updates <= upto, so a resumed run neither repeats nor skips rows."""
    if not path.exists():
        return
    rows = [line for line in path.read_text().splitlines()
            if line.strip() and json.loads(line)["update"] <= upto]
    path.write_text("".join(r + "\n" for r in rows))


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


def _finish(run_dir: Path, config: Config, elapsed: float, compile_s: float) -> None:
    from jaxuav.learning_curve import plot_learning_curve

    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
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
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_learning_curve(rows, run_dir / "learning_curve.png")
    f = summary["final"]
    print(f"done in {elapsed:.0f} s ({compile_s:.0f} s compiling). Final (last {last_updates} updates): return "
          f"{f['return']:+.3f}, UAVs at target {f['success_rate']:.1%}, crashed "
          f"{f['crash_rate']:.1%}, coverage {f['coverage']:.1%}. Run dir: {run_dir}")
