"""`python -m jaxuav.evaluate` on a smoke run: artefacts, consistent metrics, determinism,
the run's own config, and a standalone act function equal to the trainer's policy."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from conftest import CONFIGS
from jaxuav import config as config_module
from jaxuav.host import session as runner
from jaxuav.config import load
from jaxuav.evaluate import evaluate
from jaxuav.policy import Policy, PolicyLoadError
from jaxuav.mappo.agent import make_agent
from jaxuav.baselines import reference_policy
from jaxuav.evaluation import rollout_stats
from jaxuav.registry import make_env


# One episode count for every evaluation here: the compiled rollouts are then reused.
EPISODES = 16


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "run"
    assert runner.run(load(CONFIGS / "smoke.toml"), out, progress=False) == 0
    return out


def test_evaluate_writes_artefacts_with_consistent_metrics(run_dir, cli):
    # An env override after the options (here the default value, so results are unchanged).
    proc = cli("evaluate", run_dir, "--episodes", str(EPISODES), "env.wind_std=0.0")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "policy_mean" in proc.stdout and "reference" in proc.stdout
    out = run_dir / "eval"
    metrics = json.loads((out / "metrics.json").read_text())
    assert (out / "trajectories.png").stat().st_size > 10_000
    assert "plotly" in (out / "replay.html").read_text()[:3_000_000]
    header = (out / "waypoints" / "episode_0.csv").read_text().splitlines()[0]
    assert header.startswith("t_s,uav,x_m,y_m,z_m,vx_mps")
    assert metrics["overrides"] == ["env.wind_std=0.0"]
    assert set(metrics["results"]) == {"policy_mean", "policy_mean_shielded",
                                       "policy_stochastic", "reference", "reference_shielded",
                                       "random"}
    for name in ("policy_mean_shielded", "reference_shielded"):  # the safety filter's share
        shield = metrics["results"][name]["shield"]
        assert 0 <= shield["intervention_rate"] <= 1 and shield["mean_change"] >= 0
    env_uavs = metrics["num_uavs"]
    for name, r in metrics["results"].items():
        total = (r["success_rate"]["mean"] + r["crash_rate"]["mean"]
                 + r["still_flying_rate"]["mean"])
        assert total == pytest.approx(1.0, abs=1e-6), name
        causes = sum(r[f"crash_rate_{c}"]["events"] for c in ("ground", "obstacle", "uav"))
        crashed = r["crash_rate"]
        assert causes == crashed["events"]  # rates are counts of UAV flights, exact intervals
        assert crashed["trials"] == r["agent_flights"] == EPISODES * env_uavs
        assert 0.0 <= crashed["ci95"][0] <= crashed["mean"] <= crashed["ci95"][1] <= 1.0
        assert 0.0 <= r["coverage"]["mean"] <= 1.0
        assert r["episodes"] == EPISODES
        vs = r["crashes_vs_reference"]  # paired by scenario: the sign test's counts
        assert vs["a_more"] + vs["b_more"] <= EPISODES and 0 <= vs["p"] <= 1
    assert metrics["results"]["reference"]["crashes_vs_reference"]["p"] == 1.0
    # The reference row is the reference controller flown on the scenarios of the evaluation
    # seed (1000 by default), the same ones the policy met: recomputed here, and its paired
    # differences are episode by episode against those same returns.
    config = load(CONFIGS / "smoke.toml")
    env, params = make_env(config), config.env_params()
    ref = rollout_stats(env, reference_policy(env, params), jax.random.key(1000), EPISODES,
                        params)
    returns = np.asarray(ref["return"], np.float64)
    half = stats.t.ppf(0.975, EPISODES - 1) * returns.std(ddof=1) / np.sqrt(EPISODES)
    row = metrics["results"]["reference"]["return"]
    assert row["mean"] == pytest.approx(returns.mean(), abs=1e-5)
    assert row["ci95"] == pytest.approx([returns.mean() - half, returns.mean() + half], abs=1e-5)


def test_evaluation_is_deterministic_for_a_seed(run_dir):
    a = evaluate(run_dir, episodes=EPISODES, seed=5, pictures=False).results
    b = evaluate(run_dir, episodes=EPISODES, seed=5, pictures=False).results
    c = evaluate(run_dir, episodes=EPISODES, seed=6, pictures=False).results
    assert a == b
    assert a["random"]["return"] != c["random"]["return"]


def test_evaluation_uses_the_runs_config_not_the_defaults(run_dir, monkeypatch):
    # Simulate a later release whose defaults differ: evaluation must not notice.
    before = evaluate(run_dir, episodes=EPISODES, seed=3, pictures=False)

    @dataclasses.dataclass(frozen=True)
    class NewNetwork(config_module.NetworkConfig):
        fc_size: int = 512

    @dataclasses.dataclass(frozen=True)
    class NewPPO(config_module.PPOConfig):
        ent_coef: float = 0.3

    monkeypatch.setitem(config_module.SECTIONS, "network", NewNetwork)
    monkeypatch.setitem(config_module.SECTIONS, "ppo", NewPPO)
    monkeypatch.setattr(config_module.EnvConfig, "id", "UAV-8-v0")  # the default env id
    new = config_module.load()
    assert (new.fc_size, new.env.id) == (512, "UAV-8-v0")  # the "new" defaults are in force
    after = evaluate(run_dir, episodes=EPISODES, seed=3, pictures=False)
    assert after.results == before.results
    assert after.num_uavs == 2  # the smoke run's own


@pytest.mark.slow
def test_more_uavs_than_trained_and_shape_overrides_refused(run_dir, tmp_path):
    out = tmp_path / "four_uavs"
    m = evaluate(run_dir, episodes=EPISODES, num_uavs=4, pictures=False, out=out)
    assert m.num_uavs == 4 and m.trained_num_uavs == 2
    assert json.loads((out / "metrics.json").read_text())["num_uavs"] == 4
    with pytest.raises(config_module.ConfigError, match="fc_size"):
        evaluate(run_dir, episodes=EPISODES, overrides=["fc_size=64"], pictures=False)


def test_bad_run_dirs_say_what_is_wrong(tmp_path, cli):
    with pytest.raises(PolicyLoadError, match="does not exist"):
        Policy.load(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(PolicyLoadError, match="no config.json"):
        Policy.load(tmp_path / "empty")
    proc = cli("evaluate", tmp_path / "missing")
    assert proc.returncode == 2 and "does not exist" in proc.stderr


def test_policy_object_acts_as_the_trainers_policy(run_dir):
    policy = Policy.load(run_dir)
    config = policy.config
    env = make_env(config)
    n = env.num_agents
    agent = make_agent(config.network, n, env.action_size, env.obs_size, env.global_state_size)
    obs = jax.random.normal(jax.random.key(0), (3, n, env.obs_size))  # 3 steps, one env
    starts = jnp.array([True, False, False])
    dist, _ = agent.policy({"actor": policy.params}, agent.init_hidden(1)[0], obs[:, None],
                           starts[:, None])
    hidden = policy.init_hidden(n)
    for t in range(3):
        raw, _ = policy.act(obs[t], hidden, jnp.full((n,), starts[t]), shielded=False)
        action, hidden = policy.act(obs[t], hidden, jnp.full((n,), starts[t]))
        np.testing.assert_allclose(np.asarray(raw),
                                   np.clip(np.asarray(dist.mode()[t, 0]), -1, 1), atol=1e-5)
        # shield="eval" (the default): the exported policy flies through the safety filter.
        np.testing.assert_allclose(np.asarray(action),
                                   np.asarray(policy.filter(obs[t], raw)), atol=1e-6)
    with pytest.raises(ValueError, match="needs a key"):
        policy.act(obs[0], hidden, starts[:1].repeat(n), deterministic=False)
    # A rollout through the object is the one evaluation reports for the mean action.
    report = evaluate(run_dir, episodes=EPISODES, seed=5, pictures=False)
    for shielded, name in ((False, "policy_mean"), (None, "policy_mean_shielded")):
        stats = policy.rollout(env, config.env_params(), jax.random.key(5), EPISODES,
                               shielded=shielded)
        assert float(np.mean(stats["return"])) == pytest.approx(
            report.results[name]["return"]["mean"], abs=1e-6)


def test_a_saved_policy_flies_as_its_run_and_a_damaged_file_is_named(run_dir, tmp_path):
    policy = Policy.load(run_dir)
    path = tmp_path / "policy.msgpack"
    policy.save(path)
    copy = Policy.from_file(path)
    assert copy.step == policy.step and copy.config == policy.config
    env = make_env(policy.config)
    params = policy.config.env_params()
    a = policy.rollout(env, params, jax.random.key(2), 8, shielded=False)
    b = copy.rollout(env, params, jax.random.key(2), 8, shielded=False)
    np.testing.assert_array_equal(a["return"], b["return"])
    path.write_bytes(path.read_bytes()[:100])  # a torn file
    with pytest.raises(PolicyLoadError, match="policy.msgpack is not a saved jaxuav policy"):
        Policy.from_file(path)
    with pytest.raises(PolicyLoadError, match="does not exist"):
        Policy.from_file(tmp_path / "nothing.msgpack")


@pytest.mark.slow
def test_each_seed_of_a_multi_seed_run_can_be_evaluated(tmp_path):
    out = tmp_path / "two_seeds"
    config = load(CONFIGS / "smoke.toml", ["num_seeds=2", "total_timesteps=512"])
    assert runner.run(config, out, progress=False) == 0
    first = evaluate(out, episodes=EPISODES, pictures=False)
    second = evaluate(out, episodes=EPISODES, pictures=False, seed_index=1)
    assert (out / "eval" / "metrics.json").exists()
    assert json.loads((out / "eval_seed1" / "metrics.json").read_text())["trained_seed"] == 1
    assert first.trained_seed == 0
    # Same scenarios, other trained parameters: the learned policies differ, the reference not.
    assert first.results["reference"] == second.results["reference"]
    assert first.results["policy_mean"] != second.results["policy_mean"]
    with pytest.raises(PolicyLoadError, match="seed index 2, but the run trained 2 seed"):
        Policy.load(out, seed_index=2)


def test_a_wrong_simulator_choice_is_refused_before_anything_flies(run_dir, cli, monkeypatch):
    r = cli("evaluate", run_dir, "--sim", "crazyflow", "--vehicle", "cf2x", "--no-pictures")
    assert r.returncode == 2 and "--vehicle: unknown vehicle 'cf2x'; allowed: x500" in r.stderr
    r = cli("evaluate", run_dir, "--sim", "crazyflow", "--dynamics", "first_principles")
    assert r.returncode == 2 and "allowed: so_rpy, so_rpy_rotor, so_rpy_rotor_drag" in r.stderr
    # Without the extra, the command to install it.
    from jaxuav.envs import crazyflow

    monkeypatch.setattr(crazyflow, "available", lambda: False)
    r = cli("evaluate", run_dir, "--sim", "crazyflow")
    assert r.returncode == 2 and 'pip install "jaxuav[crazyflow]"' in r.stderr
    assert not (run_dir / "eval" / "crazyflow").exists()


def test_the_first_episodes_of_a_key_are_the_same_scenarios_whatever_the_number_flown():
    # What test-stage's paired differences rest on: cells that fly 3 and 8 episodes of one key
    # share their first 3 scenarios, so "paired_return" of the 8 is the 3-episode return.
    from jaxuav.experiments.cells import fly_baseline

    config = load(CONFIGS / "smoke.toml")
    few = fly_baseline("reference", config, 3, 1000)
    many = fly_baseline("reference", config, 8, 1000, paired=3)
    assert many["episodes"] == 8 and many["paired_return"]["episodes"] == 3
    assert many["paired_return"]["mean"] == pytest.approx(few["return"]["mean"], abs=1e-5)
    assert many["return"]["mean"] != pytest.approx(few["return"]["mean"], abs=1e-5)

