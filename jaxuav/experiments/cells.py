"""The kinds of cell the experiments are made of: train-and-evaluate, and fly a frozen policy.

Every evaluation flies `episodes` episodes on the scenarios of `jax.random.key(eval_seed)`
(held out: training draws its scenarios from the training seed), so every policy of every
cell meets the same scenarios of a scene.
"""

from __future__ import annotations

import functools
import json
from dataclasses import asdict
from pathlib import Path

import jax
import numpy as np

from jaxuav import config as jconfig
from jaxuav import registry, rundir
from jaxuav.baselines import random_policy, reference_policy
from jaxuav.evaluation import rollout_stats
from jaxuav.evaluation.summary import summarise
from jaxuav.experiments.grid import Cell, differences
from jaxuav.front import fly
from jaxuav.host.compiled import CompileCache
from jaxuav.host.session import train
from jaxuav.policy import POLICY_FILE, Policy, compose_by_regions  # the final policy,
#   beside a cell's record

EVAL_SEED = 1000
# The key of the scenarios a choice (e.g. rnn-placement's best LSTM placement) is made on:
# disjoint from the reported ones, so no choice is reported on the data that made it.
SELECTION_SEED = 2000
CURVE_KEYS = ("return", "success_rate", "crash_rate", "coverage", "episode_length")


class CellFailed(RuntimeError):
    """A cell's work stopped (training exited non-zero); rerunning resumes it."""


CONFIG_ENTRIES = ("config", "policy_config", "base")  # the spec entries that hold a config


def current_spec(spec: dict) -> dict:
    """A spec (or experiment settings) read from a results folder, its configs completed with
    the defaults of keys added since it was written (which keep the old behaviour)."""
    return {k: jconfig.from_dict(v).to_dict() if k in CONFIG_ENTRIES else v
            for k, v in spec.items()}


# Cell names say "env.scenario" for the env id: the committed cells were named so before ids.
NAME_ALIASES = {"env.id": "env.scenario"}


def changed_keys(config: jconfig.Config, base: jconfig.Config) -> dict:
    """{dotted key: value} where `config` differs from `base`, the seed left out, and the
    values a changed env id implies left out too (its name says them). The env's keyword
    arguments are compared at their effective values (a config stores only those that differ
    from its id's)."""
    def flat(c):
        tree = jconfig.flatten(c.to_dict())
        params = tree.pop("env.params")
        kwargs = registry.spec(c.env.id).constructor_defaults()
        tree = {**{f"env.{k}": v for k, v in kwargs.items()}, **tree}
        tree = {NAME_ALIASES.get(k, k): v for k, v in tree.items()}
        return {**tree, **{f"env.{k}": v for k, v in params.items()}}

    a, b = flat(config), flat(base)
    spec = registry.spec(config.env.id)
    implied = {f"env.{k}": v for k, v in {**spec.kwargs, **spec.params}.items()} \
        if config.env.id != base.env.id else {}
    return {k: v for k, v in sorted(a.items())
            if k != "seed" and b.get(k) != v and implied.get(k, object()) != v}


def train_cell(base: jconfig.Config, overrides: list[str], seed: int, episodes: int) -> Cell:
    """Train one seed of `base` with `overrides`, then evaluate its mean action.

    Name: the keys that differ from `base` and the seed, e.g. "critic=local,env.num_uavs=2-s0"
    ("base-s0" for the base config itself)."""
    config = jconfig.override(base, [*overrides, f"seed={seed}"])
    changed = changed_keys(config, base)
    name = ",".join(f"{k}={_short(v)}" for k, v in changed.items()) or "base"
    cost = config.total_timesteps * (num_agents(config) + 4) / 8  # UAV-steps, plus overhead
    spec = {"kind": "train", "config": config.to_dict(), "episodes": episodes,
            "eval_seed": EVAL_SEED}
    return Cell(f"{name}-s{seed}", spec, _train_and_evaluate, cost / 1e6, (POLICY_FILE,))


def _short(v) -> str:
    """A value as a cell name writes it; a list as its entries joined by "_", since brackets
    in a run directory's path are glob patterns to the checkpointer's search for its parts."""
    if isinstance(v, (list, tuple)):
        return "_".join(_short(x) for x in v)
    return json.dumps(v, separators=(",", ":")).strip('"')


def _train_and_evaluate(spec: dict, cell_dir: Path) -> dict:
    config = jconfig.from_dict(spec["config"])
    run_dir = cell_dir / "run"
    resume = (run_dir / rundir.CONFIG).exists()
    if resume:
        saved = json.loads((run_dir / rundir.CONFIG).read_text())
        diff = differences(jconfig.from_dict(saved).to_dict(), spec["config"])
        if diff:
            raise CellFailed(f"{run_dir}: an interrupted run with another config "
                             f"({'; '.join(diff[:5])}); remove it to redo the cell")
    trained = train(config, run_dir, resume=resume, progress=False, learning_curve=False,
                    cache=COMPILED)
    if trained.code != 0:
        raise CellFailed(f"{run_dir}: training exited with code {trained.code}; rerun to "
                         f"resume it")
    rows = rundir.read_metrics(run_dir / rundir.METRICS)
    summary = json.loads((run_dir / rundir.SUMMARY).read_text())
    # The state just checkpointed, from memory: the arrays Policy.load would read back.
    policy = Policy.from_state(config, trained.algorithm, trained.state, trained.updates,
                               run_dir)
    # The final policy outlives the run directory (its checkpoints need not be kept).
    policy.save(cell_dir / POLICY_FILE)
    return {
        "eval": fly_policy(policy, None, spec["episodes"], spec["eval_seed"], shielded=False),
        "curve": {"env_steps": [r["env_steps"] for r in rows],
                  **{k: [r[k] for r in rows] for k in CURVE_KEYS}},
        # Compute seconds of training summed over every invocation that trained a part of
        # it (a resumed cell is counted whole, compile excluded); the last invocation's
        # compile time.
        "train_s": float(sum(config.env_steps_per_update / r["steps_per_s"] for r in rows)),
        "compile_s": summary["compile_s"],
    }


def num_agents(config: jconfig.Config) -> int:
    return registry.make_env(config).num_agents


# The grid's compiled programs: the seeds of a cell family share them (see CompileCache).
# An experiment trains seed 0 of all its configs before seed 1 (rnn-placement: 13 configs,
# two programs each), so the cache holds every program of the grid, not the last few:
# evicted, a seed's program is traced and lowered again (seconds each).
COMPILED = CompileCache(size=64)


def fly_cell(trained: Cell, scene: str, shielded: bool, episodes: int,
             paired: int | None = None, eval_seed: int = EVAL_SEED) -> Cell:
    """Fly the frozen policy of training cell `trained` on `scene` (through the safety filter
    if `shielded`); its result is the evaluation summary. paired: a smaller number of
    episodes flown too by the cells this one is compared with (see `paired_spec`);
    eval_seed: the key of the scenarios (SELECTION_SEED for a cell a choice is made on)."""
    spec = {"kind": "fly", "policy": trained.name, "policy_config": trained.spec["config"],
            "scene": scene, "shielded": shielded, "episodes": episodes,
            "eval_seed": eval_seed, **paired_spec(episodes, paired)}
    name = f"fly-{trained.name}-on-{scene}{'-filtered' if shielded else ''}"
    return Cell(name + _episodes_tag(spec), spec, _fly, 0.02 * episodes / 1000)


def compose_cell(label: str, members: list[Cell], where: list[tuple[str, float]],
                 temperature: float = 0.005) -> Cell:
    """One policy of finished conditioned training cells, member k flying the ω whose
    where[k] component weighs at least its value, the last the rest
    (`jaxuav.policy.compose_by_regions`); its policy file lies beside its record, as a
    training cell's does, so it flies as one. Named "compose-<label>-s<its first member's
    seed>" (the members' names are too long to join)."""
    regions = ",".join(f"{c}={w}" for c, w in where)
    config = jconfig.override(jconfig.from_dict(members[0].spec["config"]), [
        "conditioning=experts", f"expert_regions={regions}",
        f"expert_temperature={temperature}"])
    spec = {"kind": "compose", "members": [m.name for m in members],
            "where": [[c, w] for c, w in where], "temperature": temperature,
            "config": config.to_dict()}
    return Cell(f"compose-{label}-s{config.seed}", spec, _compose, 0.01, (POLICY_FILE,))


def _compose(spec: dict, cell_dir: Path) -> dict:
    members = [cell_dir.parent / name for name in spec["members"]]
    missing = [m.name for m in members if not (m / POLICY_FILE).exists()]
    if missing:
        raise CellFailed(f"{cell_dir.name}: its members are not trained yet "
                         f"({', '.join(missing)}); rerun once they are")
    one = compose_by_regions([frozen_policy(m) for m in members], spec["where"],
                             spec["temperature"])
    one.save(cell_dir / POLICY_FILE)
    return {"members": spec["members"]}


def front_cell(trained: Cell, grid: np.ndarray, shielded: bool, episodes: int) -> Cell:
    """Fly the frozen weight-conditioned policy of training cell `trained` at every ω of grid
    (P, R) on the scenarios it was trained on (through the safety filter if `shielded`); its
    result is {"points": one `jaxuav.front.fly` point per ω}."""
    spec = {"kind": "front", "policy": trained.name, "policy_config": trained.spec["config"],
            "grid": np.asarray(grid, np.float64).round(6).tolist(), "shielded": shielded,
            "episodes": episodes, "eval_seed": EVAL_SEED}
    return Cell(f"front-{trained.name}{'-filtered' if shielded else ''}", spec, _front,
                0.02 * len(spec["grid"]) * episodes / 1000)


def _front(spec: dict, cell_dir: Path) -> dict:
    policy = frozen_policy(cell_dir.parent / spec["policy"])
    env, params = registry.make_from(policy.config.env)
    return {"points": fly(policy, env, params, np.asarray(spec["grid"], np.float32),
                          jax.random.key(spec["eval_seed"]), spec["episodes"],
                          spec["shielded"])}


def paired_spec(episodes: int, paired: int | None) -> dict:
    """The spec entry of a cell that flies more episodes than the cells it is compared with:
    episode i of key EVAL_SEED is the same scenario whatever the number flown (the keys of
    `jax.random.split` do not depend on how many are drawn), so the summary also records the
    mean return of the first `paired` episodes, the ones every compared cell flew."""
    return {"paired_episodes": paired} if paired is not None and paired != episodes else {}


def _episodes_tag(spec: dict) -> str:
    """A cell on other scenarios than the common ones (another key, or more episodes) says
    which in its name (its spec differs from the common cell's)."""
    key = spec["eval_seed"] != EVAL_SEED
    return (f"-key{spec['eval_seed']}" if key else "") + (
        f"-{spec['episodes']}ep" if key or "paired_episodes" in spec else "")


def frozen_policy(trained_dir: Path) -> Policy:
    """The final policy of a finished training cell (it flies on every scene); read once per
    process while the file is unchanged (a rewritten file is read again)."""
    path = trained_dir / POLICY_FILE
    stat = path.stat()
    return _read_policy(path, stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=16)
def _read_policy(path: Path, mtime_ns: int, size: int) -> Policy:
    return Policy.from_file(path)


def _fly(spec: dict, cell_dir: Path) -> dict:
    policy = frozen_policy(cell_dir.parent / spec["policy"])
    return fly_policy(policy, spec["scene"], spec["episodes"], spec["eval_seed"],
                      spec["shielded"], spec.get("paired_episodes"))


def baseline_cell(kind: str, base: jconfig.Config, scene: str, episodes: int,
                  shielded: bool = False, pso_config=None, paired: int | None = None) -> Cell:
    """Fly a non-learning planner (reference, pso, random) on `scene` with the team size and
    episode length of `base`; its result is the evaluation summary (paired: as `fly_cell`)."""
    config = jconfig.override(base, scene_overrides(scene) + _keep_size(base))
    spec = {"kind": "baseline", "planner": kind, "config": config.to_dict(), "scene": scene,
            "shielded": shielded, "episodes": episodes, "eval_seed": EVAL_SEED,
            **({"pso": asdict(pso_config)} if kind == "pso" else {}),
            **paired_spec(episodes, paired)}
    n = num_agents(config)
    cost = (0.5 * n / 4 if kind == "pso" else 0.02) * episodes / 1000
    return Cell(f"{kind}{'-filtered' if shielded else ''}-on-{scene}-n{n}{_episodes_tag(spec)}",
                spec, _baseline, cost)


def _baseline(spec: dict, cell_dir: Path) -> dict:
    config = jconfig.from_dict(spec["config"])
    pso = None
    if spec["planner"] == "pso":
        from jaxuav.baselines.pso import PSOConfig

        pso = PSOConfig(**spec["pso"])
    return fly_baseline(spec["planner"], config, spec["episodes"], spec["eval_seed"],
                        spec["shielded"], pso, spec.get("paired_episodes"))


def scene_overrides(scene: str) -> list[str]:
    """Overrides that fly a config on the named scenario: its id, and the keyword arguments
    and params the id sets (a config's own values for them would otherwise stay)."""
    spec = registry.spec(scene)
    values = {**spec.kwargs, **{k: list(v) if isinstance(v, tuple) else v
                                for k, v in spec.params.items()}}
    return [f"env.id={scene}", *(f"env.{k}={json.dumps(v)}" for k, v in values.items())]


def fly_policy(policy: Policy, scene: str | None, episodes: int, eval_seed: int,
               shielded: bool, paired: int | None = None) -> dict:
    """Summary (means and CIs over episodes) of the policy's mean action on `scene` (None:
    the scene it was trained on), bare or through the safety filter; with `paired`, also
    "paired_return" (see `with_paired_return`)."""
    config = policy.config if scene is None else jconfig.override(
        policy.config, scene_overrides(scene) + _keep_size(policy.config))
    env, params = registry.make_from(config.env)
    omega = policy.weights()
    params = policy.env_params_for(params, omega)
    flown = policy.shielded_env(env) if shielded else env
    stats = rollout_stats(flown, policy.rollout_fn(True, omega), jax.random.key(eval_seed),
                          episodes, params, init_carry=policy.init_hidden(env.num_agents))
    summary = summarise(stats, flown, params, registry.spec(config.env.id).report)
    return with_paired_return(summary, stats, paired)


def with_paired_return(summary: dict, stats: dict, paired: int | None) -> dict:
    """The summary with "paired_return": {"mean", "episodes"}, the mean return of the first
    `paired` episodes (None: the summary as it is)."""
    if paired is None:
        return summary
    return {**summary, "paired_return": {"mean": float(np.mean(stats["return"][:paired])),
                                         "episodes": int(paired)}}


def paired_return(summary: dict) -> float:
    """The mean return on the episodes a cell shares with the cells it is compared with: its
    "paired_return", or its whole return where it flew only those."""
    if "paired_return" in summary:
        return float(summary["paired_return"]["mean"])
    return float(summary["return"]["mean"])


def _keep_size(config: jconfig.Config) -> list[str]:
    """Every scene keeps the config's episode length (the quick configs fly short ones)."""
    return [f"env.max_steps={config.env_params().max_steps}"]


def fly_baseline(kind: str, config: jconfig.Config, episodes: int, eval_seed: int,
                 shielded: bool = False, pso_config=None, paired: int | None = None) -> dict:
    """Summary of a non-learning planner (reference, pso, random) flying `config`'s env, the
    reference and pso optionally through the safety filter (with the config's filter
    settings; pso plans on the bare env's state and its actions are filtered); paired: as
    `fly_policy`."""
    stats, flown, params = planner_stats(kind, config, episodes, eval_seed, shielded,
                                         pso_config)
    return with_paired_return(summarise(stats, flown, params,
                                        registry.spec(config.env.id).report), stats, paired)


def planner_stats(kind: str, config: jconfig.Config, episodes: int, eval_seed: int,
                 shielded: bool, pso_config) -> tuple[dict, object, object]:
    """(per-episode statistics, env flown, params) of `fly_baseline`."""
    env, params = registry.make_from(config.env)
    key = jax.random.key(eval_seed)  # the same episodes (reset keys, gusts) as any policy's
    flown = env
    if shielded:
        shield = registry.shield_of(config.env.id)
        flown = shield.wrap(env, shield.settings(config.safety.settings()))
    if kind == "pso":
        from jaxuav.baselines.pso import on_inner_state, pso_policy

        fn, carry = pso_policy(env, params, pso_config)
        stats = rollout_stats(flown, on_inner_state(fn) if shielded else fn, key, episodes,
                              params, carry, with_state=True)
    else:
        fn = reference_policy(env, params) if kind == "reference" else \
            random_policy(env.action_size)
        stats = rollout_stats(flown, fn, key, episodes, params)
    return {k: np.asarray(v) for k, v in stats.items()}, flown, params
