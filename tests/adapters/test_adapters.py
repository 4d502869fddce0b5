"""Tests of the PettingZoo adapter `jaxuav.adapters.to_pettingzoo` (UAVParallelEnv docstring).

PettingZoo's own API and seed tests; an episode replayed on the raw jax env with the same keys;
an agent leaving after it crashes; errors; compile-once; the 2D rendezvous env. One small
env (2 UAVs, 2 obstacles, 30-step episodes) is compiled once for the module.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

pytest.importorskip("pettingzoo")
from pettingzoo.test import parallel_api_test, parallel_seed_test

from jaxuav.adapters import to_pettingzoo
from jaxuav.env import AutoResetWrapper
from jaxuav.envs.uav import UAVEnv

MAX_STEPS = 30
AGENTS = ["uav_0", "uav_1"]


@pytest.fixture(scope="module")
def env():
    return UAVEnv(num_uavs=2, num_obstacles=2)


@pytest.fixture(scope="module")
def params(env):
    return env.default_params.replace(max_steps=MAX_STEPS)


@pytest.fixture(scope="module")
def pz(env, params):
    return to_pettingzoo(env, params)


# PettingZoo's checks only warn on most violations (e.g. dicts keyed by the wrong agents).
@pytest.mark.filterwarnings("error")
def test_pettingzoo_api_and_seed_tests(env, params, pz):
    assert pz.possible_agents == AGENTS and pz.max_num_agents == 2
    assert pz.metadata["name"] == "jaxuav_uav_v0" and pz.render_mode is None
    assert pz.observation_space("uav_0").shape == (env.obs_size,)
    assert pz.observation_space("uav_0").dtype == np.float32
    box = pz.action_space("uav_1")
    assert box.shape == (3,) and box.dtype == np.float32
    np.testing.assert_array_equal(box.low, -1.0)
    np.testing.assert_array_equal(box.high, 1.0)
    # More cycles than max_steps, so every episode runs to its end.
    parallel_api_test(pz, num_cycles=MAX_STEPS + 10)
    parallel_seed_test(lambda: to_pettingzoo(env, params), num_cycles=MAX_STEPS + 10)


def test_same_seed_same_first_observations(pz):
    first, infos = pz.reset(seed=3)
    assert infos == {agent: {} for agent in AGENTS}
    again, _ = pz.reset(seed=3)
    other, _ = pz.reset(seed=4)
    following, _ = pz.reset()  # continues seed 4's key stream
    for agent in AGENTS:
        np.testing.assert_array_equal(first[agent], again[agent])
        assert not np.array_equal(first[agent], other[agent])
        assert not np.array_equal(other[agent], following[agent])


def test_episode_matches_raw_env(env, params, pz):
    """Random actions until every agent is gone; each step equals the raw env's with the same key."""
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    rng = np.random.default_rng(0)
    obs, _ = pz.reset(seed=11)
    key = jax.random.key(11)
    key, sub = jax.random.split(key)
    ref_obs, state = reset(sub, params)
    for agent in AGENTS:
        np.testing.assert_array_equal(obs[agent], ref_obs[AGENTS.index(agent)])
    live, finished, t = list(AGENTS), set(), 0
    while pz.agents and t < MAX_STEPS:  # bounded: a bug must fail, not hang
        action = rng.uniform(-1.0, 1.0, (2, 3)).astype(np.float32)
        obs, rew, term, trunc, infos = pz.step(
            {agent: action[AGENTS.index(agent)] for agent in live})
        key, sub = jax.random.split(key)
        ref_obs, state, ref_rew, _, info = step(sub, state, action, params)
        t += 1
        assert set(obs) == set(rew) == set(term) == set(trunc) == set(infos) == set(live)
        for agent in live:
            i = AGENTS.index(agent)
            assert obs[agent].shape == (env.obs_size,) and obs[agent].dtype == np.float32
            assert pz.observation_space(agent).contains(obs[agent])
            np.testing.assert_allclose(obs[agent], ref_obs[i], atol=1e-6)
            assert isinstance(rew[agent], float)
            np.testing.assert_allclose(rew[agent], ref_rew[i], rtol=1e-6)
            np.testing.assert_allclose(infos[agent]["reward_components"],
                                       info["reward_components"][i], rtol=1e-6)
            done_i = bool(info["arrived"][i] | info["crashed"][i])
            assert term[agent] is done_i
            assert trunc[agent] is (bool(info["truncated"]) and not done_i)
            if term[agent] or trunc[agent]:
                finished.add(agent)
        live = [agent for agent in live if agent not in finished]
        assert pz.agents == live
    assert finished == set(AGENTS) and not pz.agents
    with pytest.raises(RuntimeError, match="reset"):
        pz.step({})


def test_crashed_agent_leaves_and_the_rest_truncate(pz):
    """uav_0 dives into the ground while uav_1 hovers (no wind, no gravity: a zero action holds)."""
    pz.reset(seed=0)
    dive, hover = np.array([0.0, 0.0, -1.0]), np.zeros(3)
    t = 0
    while "uav_0" in pz.agents and t < MAX_STEPS:
        obs, _, term, trunc, infos = pz.step({"uav_0": dive, "uav_1": hover})
        t += 1
    assert set(obs) == set(AGENTS) and term["uav_0"] and not trunc["uav_0"]
    assert infos["uav_0"]["crashed"] and not infos["uav_1"]["crashed"]
    assert pz.agents == ["uav_1"] and pz.num_agents == 1
    crash_step = t

    with pytest.raises(ValueError, match="uav_1"):
        pz.step({"uav_0": dive})
    while pz.agents and t < MAX_STEPS:
        # The finished agent's action is ignored; the dicts hold only the live agent.
        obs, rew, term, trunc, infos = pz.step({"uav_0": dive, "uav_1": hover})
        assert set(obs) == set(rew) == set(term) == set(trunc) == set(infos) == {"uav_1"}
        t += 1
    assert not pz.agents and trunc["uav_1"] and not term["uav_1"]

    # A crash on the episode's last step is a termination, not a truncation.
    pz.params = pz.params.replace(max_steps=crash_step)
    pz.reset(seed=0)
    for _ in range(crash_step):
        _, _, term, trunc, _ = pz.step({"uav_0": dive, "uav_1": hover})
    pz.params = pz.params.replace(max_steps=MAX_STEPS)
    assert not pz.agents
    assert (term, trunc) == ({"uav_0": True, "uav_1": False}, {"uav_0": False, "uav_1": True})


def test_bad_inputs_raise(env, params, pz):
    with pytest.raises(RuntimeError, match="reset"):
        to_pettingzoo(env, params).step({})
    with pytest.raises(TypeError, match="raw env of the jaxuav contract"):
        to_pettingzoo(AutoResetWrapper(env))
    pz.reset(seed=0)
    with pytest.raises(ValueError, match="unknown agents"):
        pz.step({"uav_0": np.zeros(3), "uav_1": np.zeros(3), "uav_9": np.zeros(3)})
    with pytest.raises(ValueError, match="shape"):
        pz.step({"uav_0": np.zeros(3), "uav_1": np.zeros((1, 3))})


def test_compiles_once(params):
    """Resets, re-seeding, new params values and whole episodes reuse one compiled reset and step."""
    counts = {"reset": 0, "step": 0}
    env = UAVEnv(num_uavs=2, num_obstacles=2)
    for name in counts:
        method = getattr(env, name)

        def counted(*args, _method=method, _name=name):
            counts[_name] += 1  # runs only while jax traces
            return _method(*args)

        setattr(env, name, counted)  # the instance attribute shadows the method
    pz = to_pettingzoo(env, params)
    for seed, max_accel in [(0, 4.0), (None, 2.0), (5, 3.0)]:
        pz.params = params.replace(max_accel=max_accel)
        pz.reset(seed=seed)
        for _ in range(MAX_STEPS):  # hovering: the episode truncates at the last step
            pz.step({agent: np.zeros(3) for agent in pz.agents})
        assert not pz.agents
    assert counts == {"reset": 1, "step": 1}


@pytest.mark.filterwarnings("error")
def test_another_env_of_the_contract_passes_the_api_test():
    """The adapter reads only the contract: the 2D rendezvous env (2 actions) passes too."""
    from jaxuav.envs.rendezvous import RendezvousEnv

    env = RendezvousEnv(num_agents=3)
    pz = to_pettingzoo(env, env.default_params.replace(max_steps=25), seed=1)
    parallel_api_test(pz, num_cycles=30)
    obs, _ = pz.reset(seed=3)
    assert pz.possible_agents == ["agent_0", "agent_1", "agent_2"]
    assert pz.action_space("agent_0").shape == (2,) and obs["agent_0"].shape == (env.obs_size,)

