"""The auto-reset wrapper on the UAV world: final observations, episode statistics."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np



from uav_fixtures import *  # noqa: F401,F403  (the module's fixtures)
from uav_helpers import *  # noqa: F401,F403

# -------------------------------------------------------------------------- AutoResetWrapper
def test_wrapper_episode_end_returns_new_first_obs_and_final_obs(J, scene, params):
    """All UAVs crash into the ground: the wrapper returns a fresh episode's first observation,
    the finished episode's last observation in final_obs, its statistics, and zeroed stats."""
    s = scene(pos={i: [40 + 40 * i, 100, 0.5] for i in range(N)}, vel=[0, 0, -4], t=17)
    raw = do_step(J, s, params)
    assert raw.info["terminated"]
    _, ws = J.wreset(jax.random.PRNGKey(0), params)
    ws = ws.replace(env_state=s)
    obs, ws2, rew, done, info = J.wstep(jax.random.PRNGKey(5), ws, jnp.zeros((N, 3)), params)
    info = np_tree(info)
    np.testing.assert_array_equal(info["final_obs"], raw.obs)
    np.testing.assert_allclose(info["final_global_state"],
                               np.asarray(J.global_state(raw.state, params)), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(rew), raw.reward)
    np.testing.assert_array_equal(np.asarray(done), raw.done)
    assert info["episode_done"]
    ep = info["episode"]
    np.testing.assert_allclose(ep["return"], raw.reward[0], rtol=1e-6)
    assert ep["length"] == 1 and ep["crashes"] == 1.0 and ep["arrivals"] == 0.0
    assert not ep["success"]
    np.testing.assert_array_equal(crash_causes(ep), [N, 0, 0])
    # The returned state and observation start a new episode.
    new = np_tree(ws2.env_state)
    assert new.t == 0 and not new.arrived.any() and not new.crashed.any()
    assert np.all(new.vel == 0.0) and np.all(new.pos[:, 2] > 0)
    np.testing.assert_allclose(np.asarray(obs), np.asarray(J.observe(ws2.env_state, params)),
                               atol=1e-6)
    assert not np.allclose(np.asarray(obs), raw.obs)
    # The critic's input for the returned obs is the new episode's global state.
    np.testing.assert_allclose(info["global_state"],
                               np.asarray(J.global_state(ws2.env_state, params)), atol=1e-6)
    assert float(ws2.stats.returns) == 0.0 and int(ws2.stats.length) == 0
    np.testing.assert_array_equal(crash_causes(ws2.stats.metrics), 0)


def test_wrapper_without_reset_keeps_the_finished_episode(J, scene, params):
    """reset=False (evaluation reads each env's first episode only): where the episode ends,
    the state, observation and statistics are the finished episode's, not a new one's."""
    s = scene(pos={i: [40 + 40 * i, 100, 0.5] for i in range(N)}, vel=[0, 0, -4], t=17)
    raw = do_step(J, s, params)
    _, ws = J.wreset(jax.random.PRNGKey(0), params)
    ws = ws.replace(env_state=s)
    step = jax.jit(functools.partial(J.wrapper.step, reset=False))
    obs, ws2, rew, done, info = step(jax.random.PRNGKey(5), ws, jnp.zeros((N, 3)), params)
    info = np_tree(info)
    assert info["episode_done"] and info["episode"]["length"] == 1
    np.testing.assert_array_equal(np.asarray(obs), raw.obs)
    assert_trees_close(np_tree(ws2.env_state), np_tree(raw.state), what="env_state")
    assert int(ws2.stats.length) == 1  # still counting: nothing was restarted
    np.testing.assert_allclose(info["global_state"], info["final_global_state"])


def test_wrapper_matches_raw_env_and_restarts_stats(J, params):
    """Without wind, the wrapper's episode is the raw env's: same rewards and obs, final_obs is
    the raw last obs, statistics are the raw sums; then a new episode starts from zero."""
    p = params.replace(max_steps=25)
    obs0, ws = J.wreset(jax.random.PRNGKey(3), p)
    s = ws.env_state
    rng = np.random.default_rng(2)
    raw_rewards, raw_comps, raw_min_sep = [], [], []
    ended_at = None
    for t in range(31):
        a = rng.uniform(-0.5, 0.5, (N, 3)).astype(np.float32)
        wobs, ws, wr, wd, winfo = J.wstep(jax.random.PRNGKey(100 + t), ws, jnp.asarray(a), p)
        wobs, winfo = np.asarray(wobs), np_tree(winfo)
        if ended_at is None:
            obs, s, r, d, info = J.step(jax.random.PRNGKey(7), s, a, p)
            r, info = np.asarray(r), np_tree(info)
            raw_rewards.append(r[0])
            raw_comps.append(info["reward_components"][0])
            raw_min_sep.append(info["min_separation"])
            np.testing.assert_array_equal(np.asarray(wr), r)
            np.testing.assert_array_equal(np.asarray(wd), np.asarray(d))
            # The observation to float32 rounding: the wrapper's program and the raw step's
            # are compiled apart, and XLA may fuse a multiply-add into one FMA in one only.
            np.testing.assert_allclose(winfo["final_obs"], np.asarray(obs), rtol=1e-6,
                                       atol=1e-7)
            ended = bool(info["terminated"] | info["truncated"])
            assert bool(winfo["episode_done"]) == ended
            if not ended:
                np.testing.assert_allclose(wobs, np.asarray(obs), rtol=1e-6, atol=1e-7)
                assert_trees_close(np_tree(ws.env_state), np_tree(s), what="env_state")
                continue
            ended_at = t
            ep = winfo["episode"]
            assert t + 1 == 25 or info["terminated"]
            np.testing.assert_allclose(ep["return"], np.sum(raw_rewards), rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(ep["components"], np.sum(raw_comps, 0), rtol=1e-5,
                                       atol=1e-6)
            assert ep["length"] == t + 1
            np.testing.assert_allclose(ep["arrivals"], info["arrived"].mean())
            np.testing.assert_allclose(ep["crashes"], info["crashed"].mean())
            assert ep["success"] == info["arrived"].all()
            np.testing.assert_allclose(ep["coverage"], info["coverage"])
            np.testing.assert_allclose(ep["min_separation"], np.min(raw_min_sep))
            assert int(ws.env_state.t) == 0 and float(ws.stats.returns) == 0.0
            after = []
        else:
            after.append(float(wr[0]))
            assert not winfo["episode_done"]
            np.testing.assert_allclose(winfo["final_obs"], wobs, rtol=1e-6, atol=1e-7)
            np.testing.assert_allclose(winfo["episode"]["return"], np.sum(after), rtol=1e-5,
                                       atol=1e-6)
            assert winfo["episode"]["length"] == len(after) == int(ws.env_state.t)
    assert ended_at is not None and ended_at < 30


def test_step_envs_is_each_envs_own_step(J, params):
    """step_envs draws fresh scenarios only on steps where some env ended (a batch-level
    branch): over steps where none, one and several of 8 envs end, its outputs are each env's
    own `step` with the same keys: the same scenarios exactly, flags and counts exactly, and
    floats to float32 rounding (two programs compiled apart; XLA may fuse a multiply-add into
    one FMA in one only)."""
    p = params.replace(max_steps=6)
    e = 8
    keys = jax.random.split(jax.random.PRNGKey(11), e)
    _, ws = jax.vmap(J.wrapper.reset, (0, None))(keys, p)
    # Envs end at different steps: their step counters start apart.
    ws = ws.replace(env_state=ws.env_state.replace(
        t=jnp.asarray([0, 0, 0, 0, 1, 2, 2, 4], jnp.int32)))
    batch = jax.jit(lambda k, s, a: J.wrapper.step_envs(k, s, a, p))
    single = jax.jit(jax.vmap(lambda k, s, a: J.wrapper.step(k, s, a, p)))
    rng = np.random.default_rng(4)
    ended = []
    for t in range(9):
        a = jnp.asarray(rng.uniform(-0.5, 0.5, (e, N, 3)).astype(np.float32))
        k = jax.random.split(jax.random.PRNGKey(50 + t), e)
        got, want = batch(k, ws, a), single(k, ws, a)
        for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            g, w = np.asarray(g), np.asarray(w)
            if np.issubdtype(g.dtype, np.floating):
                np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-5)
            else:
                np.testing.assert_array_equal(g, w)
        for field in ("target", "start", "obstacles"):  # the scenarios drawn
            np.testing.assert_array_equal(np.asarray(getattr(got[1].env_state, field)),
                                          np.asarray(getattr(want[1].env_state, field)))
        ended.append(int(np.asarray(got[4]["episode_done"]).sum()))
        ws = got[1]
    assert 0 in ended and 1 in ended and max(ended) >= 2, ended
