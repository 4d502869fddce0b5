"""Tests of the JaxMARL adapters `jaxuav.adapters.to_jaxmarl` and `from_jaxmarl`.

Both directions are checked against the other library's own machinery on the same keys:
a UAVEnv under JaxMARL's `LogWrapper` against jaxuav's `AutoResetWrapper`, and JaxMARL's MPE
simple_spread (continuous actions, and its discrete moves) under jaxuav's `AutoResetWrapper`
against `LogWrapper`.
JaxMARL's training scripts (IPPO, MAPPO, ...) are not part of its wheel, so its wrapper stands
in for them; the reverse direction trains with jaxuav's own trainer.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

jaxmarl = pytest.importorskip("jaxmarl")
from jaxmarl.environments.spaces import Discrete
from jaxmarl.wrappers.baselines import LogWrapper

from jaxuav.adapters import from_jaxmarl, to_jaxmarl
from jaxuav.config import load
from jaxuav.env import AutoResetWrapper, MultiAgentEnv
from jaxuav.envs.uav import UAVEnv
from jaxuav.train import make_train

MAX_STEPS = 30
NUM_ENVS, NUM_STEPS = 4, 200  # several episodes per env, with resets inside the scan


def spread():
    return jaxmarl.make("MPE_simple_spread_v3", action_type="Continuous")


def side_by_side(marl, contract, params, action_size, key):
    """NUM_STEPS steps of NUM_ENVS envs, `LogWrapper(marl)` and `AutoResetWrapper(contract)`
    on the same keys and the same uniform actions in [-1, 1] (the JaxMARL side gets them
    mapped by `to_marl`: onto each agent's Box, or, for Discrete spaces, the argmax, which is
    what a one-hot row means); returns both sides' outputs per step, stacked (T, E, ...)."""
    log, auto = LogWrapper(marl), AutoResetWrapper(contract)
    n = contract.num_agents
    keys = jax.random.split(key, NUM_ENVS)
    _, log_state = jax.vmap(log.reset)(keys)
    _, auto_state = jax.vmap(auto.reset, (0, None))(keys, params)

    def to_marl(a):  # (E, N, A) in [-1, 1] -> {agent: (E, A_agent)} in the agent's space
        out = {}
        for i, agent in enumerate(marl.agents):
            space = marl.action_space(agent)
            if isinstance(space, Discrete):
                out[agent] = jax.numpy.argmax(a[:, i, :space.n], -1)
                continue
            out[agent] = space.low + (a[:, i, :space.shape[0]] + 1.0) * 0.5 * (
                space.high - space.low)
        return out

    def step(carry, key):
        log_state, auto_state = carry
        k_act, k_env = jax.random.split(key)
        a = jax.random.uniform(k_act, (NUM_ENVS, n, action_size), minval=-1.0, maxval=1.0)
        env_keys = jax.random.split(k_env, NUM_ENVS)
        obs_m, log_state, rew_m, done_m, info_m = jax.vmap(log.step)(env_keys, log_state,
                                                                     to_marl(a))
        obs_j, auto_state, rew_j, done_j, info_j = jax.vmap(auto.step, (0, 0, 0, None))(
            env_keys, auto_state, a, params)
        out = {"marl": (obs_m, rew_m, done_m, info_m), "jaxuav": (obs_j, rew_j, done_j, info_j)}
        return (log_state, auto_state), out

    _, out = jax.lax.scan(step, (log_state, auto_state), jax.random.split(key, NUM_STEPS))
    return out


@pytest.fixture(scope="module")
def uav():
    env = UAVEnv(num_uavs=2, num_obstacles=2)
    return env, env.default_params.replace(max_steps=MAX_STEPS)


def test_uav_env_under_jaxmarl_log_wrapper_matches_jaxuav_episodes(uav):
    env, params = uav
    marl = to_jaxmarl(env, params)
    agents = ["uav_0", "uav_1"]
    assert marl.agents == agents and marl.num_agents == 2
    for agent in agents:
        assert marl.observation_space(agent).shape == (env.obs_size,)
        box = marl.action_space(agent)
        assert box.shape == (3,) and (box.low, box.high) == (-1.0, 1.0)

    out = jax.device_get(jax.jit(side_by_side, static_argnums=(0, 1, 3))(
        marl, env, params, env.action_size, jax.random.key(0)))
    obs_m, rew_m, done_m, info_m = out["marl"]
    obs_j, rew_j, done_j, info_j = out["jaxuav"]

    # The same trajectories, resets included: JaxMARL's step splits its key as jaxuav's does.
    # (Values to float32 rounding: XLA fuses the env's step differently in each wrapper.)
    np.testing.assert_allclose(np.stack([obs_m[a] for a in agents], 2), obs_j, atol=1e-5)
    np.testing.assert_allclose(np.stack([rew_m[a] for a in agents], 2), rew_j, rtol=1e-5,
                               atol=1e-7)
    np.testing.assert_array_equal(np.stack([done_m[a] for a in agents], 2),
                                  done_j | info_j["episode_done"][..., None])
    ended = done_m["__all__"]
    np.testing.assert_array_equal(ended, info_j["episode_done"])
    assert ended.sum(0).min() >= NUM_STEPS // MAX_STEPS  # every env finished episodes

    # LogWrapper's episode statistics are jaxuav's: per agent, the team return and length.
    returns, lengths = info_m["returned_episode_returns"][ended], info_m[
        "returned_episode_lengths"][ended]
    for i in range(len(agents)):
        # Float sums of the same rewards in another order: a return near 0 needs an atol.
        np.testing.assert_allclose(returns[:, i], info_j["episode"]["return"][ended],
                                   rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(lengths[:, i], info_j["episode"]["length"][ended])
    assert np.all((lengths >= 1) & (lengths <= MAX_STEPS)) and np.any(lengths == MAX_STEPS)
    np.testing.assert_array_equal(info_m["returned_episode"], np.stack([ended] * 2, -1))

    # Every info entry is per agent, (T, E, N), as JaxMARL's training loops reshape it.
    assert all(v.shape == (NUM_STEPS, NUM_ENVS, 2) for v in info_m.values())
    np.testing.assert_array_equal(info_m["truncated"][..., 0], info_j["truncated"])
    np.testing.assert_allclose(info_m["reward_safety"], info_j["reward_components"][..., 1],
                               rtol=1e-5, atol=1e-7)
    box = marl.observation_space("uav_0")
    assert bool(box.contains(obs_m["uav_0"]))


def test_mpe_spread_on_the_contract_matches_jaxmarl_episodes():
    marl = spread()
    env = from_jaxmarl(marl)
    assert isinstance(env, MultiAgentEnv)
    assert (env.num_agents, env.obs_size, env.action_size) == (3, 18, 5)
    assert env.global_state_size == 3 * 18 + 3 and env.reward_components == ("reward",)
    assert env == from_jaxmarl(marl) and hash(env) == hash(from_jaxmarl(marl))
    assert env != from_jaxmarl(spread())
    params = env.default_params
    assert env.check_params(params) == []

    out = jax.device_get(jax.jit(side_by_side, static_argnums=(0, 1, 3))(
        marl, env, params, env.action_size, jax.random.key(1)))
    obs_m, rew_m, done_m, info_m = out["marl"]
    obs_j, rew_j, done_j, info_j = out["jaxuav"]
    agents = marl.agents
    np.testing.assert_allclose(np.stack([obs_m[a] for a in agents], 2), obs_j, atol=1e-5)
    team = np.mean(np.stack([rew_m[a] for a in agents], -1), -1)
    np.testing.assert_allclose(rew_j, np.stack([team] * 3, -1), rtol=1e-6)

    # Episodes end only at MPE's step limit (max_steps + 1 = 26 steps): truncated, never
    # terminated, every agent done.
    ended = info_j["episode_done"]
    np.testing.assert_array_equal(ended, done_m["__all__"])
    np.testing.assert_array_equal(info_j["truncated"], ended)
    assert not info_j["terminated"].any() and ended.sum() == NUM_ENVS * (NUM_STEPS // 26)
    np.testing.assert_array_equal(done_j, np.stack([ended] * 3, -1))
    assert np.all(info_j["episode"]["length"][ended] == marl.max_steps + 1)
    # The team return is the mean of the agents' returns that LogWrapper logs.
    np.testing.assert_allclose(info_j["episode"]["return"][ended],
                               info_m["returned_episode_returns"][ended].mean(-1), rtol=1e-5)
    # jaxuav's wrapper, not MPE's step, reset the env: the final observation is the moving
    # end of the old episode (velocities, its first 2 entries, nonzero), the returned one a
    # fresh start at rest.
    assert np.all(np.abs(info_j["final_obs"][ended][..., :2]).sum(-1) > 0)
    np.testing.assert_array_equal(obs_j[ended][..., :2], 0.0)
    assert not info_j["arrived"].any() and not info_j["crashed"].any()
    assert env.observation_spec(params).contains(obs_j[0, 0])
    gs = info_j["global_state"][0, 0]
    assert env.global_state_spec(params).contains(gs)
    np.testing.assert_array_equal(gs[:, -3:], np.eye(3))
    np.testing.assert_array_equal(gs[:, :-3], np.broadcast_to(obs_j[0, 0].ravel(), (3, 54)))


def test_mpe_spread_with_discrete_moves_matches_jaxmarl_episodes():
    """With its 5 discrete moves (JaxMARL's default, as its baselines train it), the action
    spec is categorical, a row's argmax (a one-hot row: its choice) is the move, and the
    episodes are JaxMARL's own; back through `to_jaxmarl` and `to_pettingzoo` the moves are
    Discrete spaces again, and PettingZoo's API test passes."""
    from pettingzoo.test import parallel_api_test

    from jaxuav.adapters import to_pettingzoo

    marl = jaxmarl.make("MPE_simple_spread_v3")
    env = from_jaxmarl(marl)
    spec = env.action_spec(())
    assert spec.categorical and (env.action_size, spec.low, spec.high) == (5, 0.0, 1.0)
    assert not from_jaxmarl(spread()).action_spec(()).categorical
    out = jax.device_get(jax.jit(side_by_side, static_argnums=(0, 1, 3))(
        marl, env, (), env.action_size, jax.random.key(2)))
    obs_m, rew_m, done_m, _ = out["marl"]
    obs_j, rew_j, _, info_j = out["jaxuav"]
    np.testing.assert_allclose(np.stack([obs_m[a] for a in marl.agents], 2), obs_j, atol=1e-5)
    np.testing.assert_allclose(rew_j[..., 0], np.mean(np.stack(
        [rew_m[a] for a in marl.agents], -1), -1), rtol=1e-6)
    np.testing.assert_array_equal(info_j["episode_done"], done_m["__all__"])

    back = to_jaxmarl(env)
    assert all(isinstance(back.action_space(a), Discrete) and back.action_space(a).n == 5
               for a in back.agents)
    _, state = back.reset(jax.random.key(0))
    moves = {agent: jax.numpy.int32(k) for agent, k in zip(back.agents, (1, 2, 4))}
    _, after, *_ = back.step_env(jax.random.key(1), state, moves)
    _, direct, *_ = marl.step_env(jax.random.key(1), state.env_state.env_state, moves)
    np.testing.assert_allclose(after.env_state.env_state.p_pos, direct.p_pos, atol=1e-6)

    pz = to_pettingzoo(env, seed=1)
    assert pz.action_space("agent_0").n == 5
    parallel_api_test(pz, num_cycles=30)
    pz.reset(seed=0)
    with pytest.raises(ValueError, match=r"action of agent_0 must be an int in \[0, 5\)"):
        pz.step({agent: 5 for agent in pz.agents})


def test_agents_with_different_observation_sizes_are_zero_padded():
    marl = jaxmarl.make("MPE_simple_adversary_v3", action_type="Continuous")
    sizes = [marl.observation_space(a).shape[0] for a in marl.agents]
    env = from_jaxmarl(marl)
    assert len(set(sizes)) == 2 and env.obs_size == max(sizes)
    obs, state = jax.jit(env.reset)(jax.random.key(0), env.default_params)
    raw = marl.get_obs(state.env_state)
    for i, (agent, size) in enumerate(zip(marl.agents, sizes)):
        np.testing.assert_array_equal(obs[i, :size], raw[agent])
        np.testing.assert_array_equal(obs[i, size:], 0.0)
    assert env.global_state(state, ()).shape == (len(sizes), env.global_state_size)


def test_the_step_limit_truncates_or_terminates_as_asked():
    """MPE's step limit ends an episode as a truncation (values bootstrap past it) by default,
    and as a termination with time_limit "terminate" (the fixed-horizon task, as JaxMARL's
    baselines train it); envs that differ in it are different envs, and a wrong value names
    the key."""
    from jaxuav.config import ConfigError
    from jaxuav.registry import make_env

    marl = jaxmarl.make("MPE_simple_spread_v3")
    moves = jax.numpy.zeros((3, 5)).at[:, 0].set(1.0)
    for time_limit in ("truncate", "terminate"):
        env = from_jaxmarl(marl, time_limit)
        _, state = env.reset(jax.random.key(0), ())
        last = state.replace(env_state=state.env_state.replace(step=marl.max_steps))
        *_, done, info = env.step(jax.random.key(1), last, moves, ())
        assert bool(info["truncated"]) == (time_limit == "truncate")
        assert bool(info["terminated"]) == (time_limit == "terminate") and done.all()
        *_, info = env.step(jax.random.key(1), state, moves, ())  # mid-episode: neither
        assert not info["truncated"] and not info["terminated"]
    assert from_jaxmarl(marl, "terminate") != from_jaxmarl(marl)
    made = [make_env(load(None, ["env.id=MPE-simple-spread-discrete-v3", *extra]))
            for extra in ([], ["env.time_limit=terminate"], ["env.time_limit=terminate"])]
    assert made[0] != made[1] and made[1] == made[2] and hash(made[1]) == hash(made[2])
    with pytest.raises(ConfigError, match="env.time_limit: 'stop' is not one of truncate, "
                                          "terminate"):
        make_env(load(None, ["env.id=MPE-simple-spread-discrete-v3", "env.time_limit=stop"]))
    with pytest.raises(ConfigError, match="env.action_type: 'Foo' is not one of Continuous"):
        make_env(load(None, ["env.id=MPE-simple-spread-v3", "env.action_type=Foo"]))


def test_bad_inputs_raise(uav):
    env, params = uav
    with pytest.raises(TypeError, match="raw env"):
        to_jaxmarl(AutoResetWrapper(env), params)
    with pytest.raises(ValueError, match="invalid params"):
        to_jaxmarl(env, params.replace(start_x=params.obstacle_x))  # starts among obstacles
    with pytest.raises(TypeError, match="Box observation spaces"):
        from_jaxmarl(jaxmarl.make("switch_riddle"))  # MultiDiscrete observations
    with pytest.raises(TypeError, match="MultiAgentEnv"):
        from_jaxmarl(LogWrapper(spread()))  # wrappers auto-reset inside step


@pytest.mark.slow
@pytest.mark.xla_defaults
def test_jaxuav_trainer_learns_mpe_spread_with_discrete_moves():
    """Feed-forward MAPPO (rnn=none, the cheapest to compile) on simple_spread's discrete
    moves, as JaxMARL's baselines train it: a categorical actor (no log_std; its entropy
    starts at ln 5, the PPO ratio is 1 on the first minibatch) whose mean team return (26
    steps, about -26 at the start) rises by more than 2 over 200 updates."""
    env = from_jaxmarl(jaxmarl.make("MPE_simple_spread_v3"))
    config = load(None, ["total_timesteps=166400", "num_envs=16", "num_steps=52",
                         "chunk_length=13", "fc_size=32", "lr=3e-3", "rnn=none"])
    state, metrics = jax.jit(make_train(config, env, env.default_params))(jax.random.key(0))
    metrics = jax.device_get(metrics)
    assert "log_std" not in state.params["actor"]["params"]
    assert all(np.all(np.isfinite(v)) for v in metrics.values())
    np.testing.assert_allclose(metrics["entropy"][0], np.log(5.0), atol=2e-3)
    np.testing.assert_array_less(metrics["first_ratio_deviation"], 1e-5)
    np.testing.assert_array_equal(metrics["episode_length"], 26.0)
    returns = metrics["return"]  # (200,) mean team return of each update's episodes
    assert returns[-20:].mean() > returns[:20].mean() + 2.0, returns
