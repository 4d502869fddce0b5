"""Invariants over long random, windy and adversarial rollouts under the auto-reset wrapper."""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuav.env import AutoResetWrapper


from uav_fixtures import *  # noqa: F401,F403  (the module's fixtures)
from uav_helpers import *  # noqa: F401,F403

# ------------------------------------------------------------------------------- rollouts
def adversarial_actions(t, b, n):
    """16 adversarial policies, one per env (see ADV)."""
    a = np.zeros((t, b, n, 3), np.float32)
    a[:, ADV["plus"]] = 1.0
    a[:, ADV["minus"]] = -1.0
    a[:, ADV["huge"]] = 1e30
    a[:, ADV["neg_huge"]] = -3.4e38
    a[:, ADV["nan"]] = np.nan
    a[:, ADV["inf"]] = np.inf
    a[:, ADV["neg_inf"]] = -np.inf
    a[:, ADV["alternating"]] = np.where(np.arange(t) % 2 == 0, 1.0, -1.0)[:, None, None]
    a[:, ADV["dive"]] = [0.3, 0.0, -1.0]
    a[:, ADV["climb"]] = [0.3, 0.0, 1.0]
    a[:, ADV["wall_px"]] = [1.0, 0.0, 0.0]
    a[:, ADV["wall_mx"]] = [-1.0, 0.0, 0.0]
    a[:, ADV["wall_py"]] = [0.0, 1.0, 0.2]
    a[:, ADV["wall_my"]] = [0.0, -1.0, -0.05]
    rng = np.random.default_rng(0)
    specials = np.array([np.nan, np.inf, -np.inf, 1e38, -1e38, 3.4e38, 0, 1, -1, 0.5, -2.0],
                        np.float32)
    a[:, ADV["mixed"]] = rng.choice(specials, size=(t, n, 3))
    a[:, ADV["big_random"]] = rng.normal(size=(t, n, 3)) * 10.0
    return a


ADV = {name: i for i, name in enumerate(
    ["plus", "minus", "huge", "neg_huge", "nan", "inf", "neg_inf", "alternating", "dive", "climb",
     "wall_px", "wall_mx", "wall_py", "wall_my", "mixed", "big_random"])}


@pytest.fixture(scope="module")
def rollout_fn(env):
    """jit: B_ROLL envs under AutoResetWrapper, scanned over T_ROLL given actions."""
    wrapper = AutoResetWrapper(env)

    def rollout(key, actions, params):
        t, b = actions.shape[:2]
        k_reset, k_steps = jax.random.split(key)
        _, s0 = jax.vmap(wrapper.reset, (0, None))(jax.random.split(k_reset, b), params)

        def body(s, xs):
            k, a = xs
            obs, s2, r, d, info = jax.vmap(wrapper.step, (0, 0, 0, None))(
                jax.random.split(k, b), s, a, params)
            obs_of_state = jax.vmap(env.observe, (0, None))(s2.env_state, params)
            return s2, dict(obs=obs, state=s2, reward=r, done=d, info=info,
                            obs_of_state=obs_of_state)

        _, out = jax.lax.scan(body, s0, (jax.random.split(k_steps, t), actions))
        return s0, out

    return jax.jit(rollout)


def _run_rollout(rollout_fn, key, actions, params):
    s0, out = rollout_fn(jax.random.PRNGKey(key), jnp.asarray(actions), params)
    ro = np_tree(out)
    ro.update(s0=np_tree(s0), params=params, actions=actions)
    # The env state before each step: the initial state, then the states the wrapper returned.
    ro["prev"] = jax.tree.map(lambda a0, a: np.concatenate([a0[None], a[:-1]], 0),
                              ro["s0"], ro["state"])
    return ro


@pytest.fixture(scope="module")
def random_rollout(rollout_fn, params, env):
    a = jax.random.uniform(jax.random.PRNGKey(11), (T_ROLL, B_ROLL, N, 3), minval=-1, maxval=1)
    return _run_rollout(rollout_fn, 1, np.asarray(a), params)


@pytest.fixture(scope="module")
def windy_short_rollout(rollout_fn, params):
    """Other physical numbers (same compiled rollout): short episodes, wind, slower UAVs."""
    p = params.replace(max_steps=50, wind_std=1.5, max_speed_h=9.0, max_speed_v=3.0,
                       collision_distance=4.0, safe_distance=15.0)
    a = jax.random.uniform(jax.random.PRNGKey(12), (T_ROLL, B_ROLL, N, 3), minval=-1.5,
                           maxval=1.5)
    return _run_rollout(rollout_fn, 2, np.asarray(a), p)


@pytest.fixture(scope="module")
def adversarial_rollout(rollout_fn, params):
    return _run_rollout(rollout_fn, 3, adversarial_actions(T_ROLL, B_ROLL, N), params)


@pytest.fixture(scope="module", params=["random_rollout", "windy_short_rollout",
                                        "adversarial_rollout"])
def rollout(request):
    return request.getfixturevalue(request.param)


def _es(ro):
    """The env states the wrapper returned, (T, B, ...)."""
    return ro["state"].env_state


def test_rollout_positions_inside_arena(rollout, env):
    p = rollout["params"]
    upper = np.array([p.arena_size, p.arena_size, p.ceiling])
    for name, pos in [("s0", rollout["s0"].env_state.pos), ("state", _es(rollout).pos)]:
        assert np.all(pos >= -TOL), f"{name}: position below 0 (min {pos.min(axis=(0, 1, 2))})"
        assert np.all(pos <= upper + TOL), f"{name}: position above the box"
    # The final observation of a finished episode (before the reset) is inside the box too.
    own = env.obs_layout.decode(rollout["info"]["final_obs"]).position
    assert np.all(np.abs(own) <= 1.0 + 1e-5)


def test_rollout_speed_limits(rollout, env):
    p = rollout["params"]
    vel = _es(rollout).vel
    hspeed = np.linalg.norm(vel[..., :2], axis=-1)
    assert hspeed.max() <= p.max_speed_h + TOL
    assert np.abs(vel[..., 2]).max() <= p.max_speed_v + TOL
    final_vel = env.obs_layout.decode(rollout["info"]["final_obs"]).velocity  # before any reset
    assert np.all(np.abs(final_vel) <= 1.0 + 1e-5)


def test_rollout_everything_finite(rollout):
    """obs, state, reward, done and every info entry are finite; min_separation may be +inf
    (fewer than two UAVs flying), but never NaN or negative."""
    state = rollout["state"]
    stats_metrics = dict(state.stats.metrics)
    info = dict(rollout["info"])
    step_metrics = dict(info.pop("metrics"))
    episode = dict(info.pop("episode"))
    min_seps = {"info.min_separation": info.pop("min_separation"),
                "info.metrics.min_separation": step_metrics.pop("min_separation"),
                "episode.min_separation": episode.pop("min_separation"),
                "stats.min_separation": stats_metrics.pop("min_separation")}
    groups = {"obs": rollout["obs"], "env_state": state.env_state, "reward": rollout["reward"],
              "stats": state.stats.replace(metrics=stats_metrics)}
    groups.update(info=info, step_metrics=step_metrics, episode=episode)
    for group, tree in groups.items():
        for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
            leaf = np.asarray(leaf)
            if leaf.dtype.kind == "f":
                assert np.all(np.isfinite(leaf)), f"{group}{jax.tree_util.keystr(path)}"
    for name, v in min_seps.items():
        assert not np.any(np.isnan(v)) and np.all(v >= 0.0), name


def test_rollout_coverage_never_decreases_within_episode(rollout):
    cont = ~rollout["info"]["episode_done"]  # (T, B): the returned state continues the episode
    cur, prev = _es(rollout).covered, rollout["prev"].env_state.covered
    lost = prev & ~cur  # (T, B, G, G)
    assert not np.any(lost[cont]), "a covered cell became uncovered within an episode"
    prev_frac = prev.mean(axis=(-1, -2))
    assert np.all(rollout["info"]["coverage"] >= prev_frac - 1e-6)  # incl. the final step
    np.testing.assert_allclose(rollout["info"]["coverage"][cont],
                               cur.mean(axis=(-1, -2))[cont], atol=1e-6)


def test_rollout_arrived_and_crashed_are_absorbing(rollout):
    """Once arrived / crashed, always so within an episode; a UAV is never both."""
    prev, info = rollout["prev"].env_state, rollout["info"]
    for key in ("arrived", "crashed"):
        assert np.all(info[key] >= getattr(prev, key)), f"{key} was undone within an episode"
        cont = ~info["episode_done"]
        np.testing.assert_array_equal(getattr(_es(rollout), key)[cont], info[key][cont])
    assert not np.any(info["arrived"] & info["crashed"])
    np.testing.assert_array_equal(info["arrived"] & ~prev.arrived, info["arrived_now"])
    causes = info["crash_ground"] | info["crash_obstacle"] | info["crash_uav"]
    np.testing.assert_array_equal(info["crashed"] & ~prev.crashed, causes)
    exclusive = (info["crash_ground"].astype(int) + info["crash_obstacle"]
                 + info["crash_uav"])
    assert exclusive.max() <= 1, "a crash is attributed to more than one cause"


def test_rollout_stopped_uavs_stay_put(rollout, env):
    """Arrived and crashed UAVs keep their position and have zero velocity until the reset,
    whatever actions they are sent."""
    prev, cur = rollout["prev"].env_state, _es(rollout)
    stopped = (prev.arrived | prev.crashed) & ~rollout["info"]["episode_done"][..., None]
    np.testing.assert_array_equal(cur.pos[stopped], prev.pos[stopped])
    for s in (prev, cur):
        assert np.all(s.vel[s.arrived | s.crashed] == 0.0)
    # At an episode end the final observation still shows stopped UAVs where they were.
    p = rollout["params"]
    end = (prev.arrived | prev.crashed) & rollout["info"]["episode_done"][..., None]
    scale = np.array([p.arena_size / 2, p.arena_size / 2, p.ceiling / 2])
    np.testing.assert_allclose(env.obs_layout.decode(rollout["info"]["final_obs"]).position[end],
                               prev.pos[end] / scale - 1.0, atol=1e-5)


def test_rollout_done_flags_consistent(rollout):
    p, info, prev = rollout["params"], rollout["info"], rollout["prev"].env_state
    flying_after = ~(info["arrived"] | info["crashed"])
    term, trunc = info["terminated"], info["truncated"]
    np.testing.assert_array_equal(term, ~flying_after.any(-1))
    np.testing.assert_array_equal(trunc, (prev.t + 1 >= p.max_steps) & ~term)
    np.testing.assert_array_equal(
        rollout["done"], ~flying_after | term[..., None] | trunc[..., None])
    np.testing.assert_array_equal(info["episode_done"], term | trunc)
    # t counts steps in the episode and restarts at 0 on a new episode.
    np.testing.assert_array_equal(_es(rollout).t, np.where(info["episode_done"], 0, prev.t + 1))


def test_rollout_truncation_exactly_at_max_steps(rollout, env):
    p, info = rollout["params"], rollout["info"]
    t = _es(rollout).t
    assert t.max() <= p.max_steps - 1 and t.min() >= 0
    length = info["episode"]["length"]
    done = info["episode_done"]
    np.testing.assert_array_equal(length[info["truncated"]], p.max_steps)
    assert np.all(length[done] <= p.max_steps)
    np.testing.assert_array_equal(length[done], rollout["prev"].env_state.t[done] + 1)
    # The time-left entry of the final observation of a truncated episode is exactly 0.
    time_left = env.obs_layout.decode(info["final_obs"]).time_left
    np.testing.assert_allclose(time_left[info["truncated"]], 0.0, atol=1e-6)


def test_rollout_episode_ends_happen(random_rollout, windy_short_rollout, adversarial_rollout):
    """The rollouts really exercise resets: truncations with random actions, terminations with
    adversarial ones (else the invariant tests would check little)."""
    assert random_rollout["info"]["episode_done"].sum() >= B_ROLL  # 200-step episodes
    assert random_rollout["info"]["truncated"].any()
    assert windy_short_rollout["info"]["truncated"].sum() >= B_ROLL
    assert adversarial_rollout["info"]["terminated"].sum() >= 10
    for ro in (random_rollout, windy_short_rollout, adversarial_rollout):
        assert ro["info"]["crashed"].any()


def test_rollout_observations_bounded_and_consistent(rollout, env):
    lay = env.obs_layout
    for name in ("obs", "obs_of_state"):
        o = rollout[name]
        assert o.shape == (T_ROLL, B_ROLL, N, env.obs_size)
        assert o.dtype == np.float32
    obs, final = rollout["obs"], rollout["info"]["final_obs"]
    # The returned observation is the observation of the returned state (the new episode's
    # first one after a reset).
    np.testing.assert_allclose(obs, rollout["obs_of_state"], atol=1e-6)
    cont = ~rollout["info"]["episode_done"]
    # Where the episode goes on, final_obs is the returned obs (to float rounding: the two are
    # computed by different fusions, which may contract multiply-adds differently).
    np.testing.assert_allclose(final[cont], obs[cont], atol=1e-6)
    for o in (obs, final):
        b = lay.decode(o)
        nb, ob = lay.neighbour_fields(b.neighbours), lay.obstacle_fields(b.obstacles)
        assert np.abs(o).max() <= 3.0
        assert np.all(np.abs(b.position) <= 1.0 + 1e-5)
        assert np.all(np.abs(b.velocity) <= 1.0 + 1e-5)
        np.testing.assert_allclose(
            np.linalg.norm(b.target_direction, axis=-1)[b.target_distance > 1e-3], 1.0, atol=1e-4)
        assert np.all((b.time_left >= 0.0) & (b.time_left <= 1.0))
        masks = np.concatenate([nb.visible, ob.visible, b.patch], -1)
        assert np.all((masks == 0.0) | (masks == 1.0))
        assert np.all((b.rays >= 0.0) & (b.rays <= 1.0))
        vis = nb.visible == 1.0
        assert np.all(np.linalg.norm(nb.rel_pos, axis=-1)[vis] < 1.0 + 1e-5)
        assert np.all(b.neighbours[~vis] == 0.0)  # empty slots are all zero
        assert np.all(b.obstacles[ob.visible == 0.0] == 0.0)


def test_rollout_reward_is_team_weighted_sum(rollout):
    p, r, comps = rollout["params"], rollout["reward"], rollout["info"]["reward_components"]
    assert r.shape == (T_ROLL, B_ROLL, N) and comps.shape == (T_ROLL, B_ROLL, N, 3)
    np.testing.assert_array_equal(r, np.broadcast_to(r[..., :1], r.shape))
    np.testing.assert_allclose(r, comps @ np.asarray(p.reward_weights), rtol=1e-5, atol=1e-7)
    cells = comps[..., 2] * 20 ** 2  # r_coverage is a whole number of cells / G^2
    np.testing.assert_allclose(cells, np.round(cells), atol=1e-3)
    assert np.all(comps[..., 2] >= 0.0)


def test_rollout_episode_statistics_match_manual_accumulation(rollout):
    """info["episode"] (return, components, length, arrivals, crashes, success, crash causes,
    min separation) equals a manual accumulation over each episode; stats restart after it."""
    info, r = rollout["info"], rollout["reward"]
    ep = info["episode"]
    ret = np.zeros(B_ROLL)
    comps = np.zeros((B_ROLL, 3))
    length = np.zeros(B_ROLL, int)
    causes = np.zeros((B_ROLL, 3), int)
    min_sep = np.full(B_ROLL, np.inf)
    checked = 0
    for t in range(T_ROLL):
        ret += r[t, :, 0]
        comps += info["reward_components"][t, :, 0]
        length += 1
        causes += np.stack([info[k][t].sum(-1) for k in
                            ("crash_ground", "crash_obstacle", "crash_uav")], -1)
        min_sep = np.minimum(min_sep, info["min_separation"][t])
        d = info["episode_done"][t]
        stats = rollout["state"].stats
        np.testing.assert_allclose(ep["return"][t], ret, rtol=1e-4, atol=1e-4)
        np.testing.assert_array_equal(ep["length"][t], length)
        np.testing.assert_array_equal(crash_causes(ep)[t], causes)
        np.testing.assert_allclose(ep["components"][t], comps, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(ep["min_separation"][t], min_sep, rtol=1e-6)
        if d.any():
            checked += d.sum()
            np.testing.assert_allclose(ep["arrivals"][t][d], info["arrived"][t][d].mean(-1))
            np.testing.assert_allclose(ep["crashes"][t][d], info["crashed"][t][d].mean(-1))
            np.testing.assert_array_equal(ep["success"][t][d], info["arrived"][t][d].all(-1))
            np.testing.assert_allclose(ep["coverage"][t][d], info["coverage"][t][d])
        ret[d], comps[d], length[d], causes[d], min_sep[d] = 0.0, 0.0, 0, 0, np.inf
        # The carried statistics restart after an episode end and track the running ones.
        np.testing.assert_allclose(stats.returns[t], ret, rtol=1e-4, atol=1e-4)
        np.testing.assert_array_equal(stats.length[t], length)
        np.testing.assert_array_equal(stats.length[t], rollout["state"].env_state.t[t])
    assert checked >= B_ROLL


def test_adversarial_rollout_events(adversarial_rollout, params):
    ro = adversarial_rollout
    info, pos = ro["info"], _es(ro).pos
    nonfinite, clipped = info["action_nonfinite"], info["action_clipped"]
    for name in ("nan", "inf", "neg_inf"):
        assert np.all(nonfinite[:, ADV[name]] == 3) and np.all(clipped[:, ADV[name]] == 0), name
    for name in ("huge", "neg_huge"):
        assert np.all(clipped[:, ADV[name]] == 3) and np.all(nonfinite[:, ADV[name]] == 0), name
    for name in ("plus", "minus", "alternating", "dive", "climb"):
        assert np.all(nonfinite[:, ADV[name]] == 0) and np.all(clipped[:, ADV[name]] == 0), name
    mixed = ro["actions"][:, ADV["mixed"]]
    np.testing.assert_array_equal(nonfinite[:, ADV["mixed"]], (~np.isfinite(mixed)).sum(-1))
    np.testing.assert_array_equal(clipped[:, ADV["mixed"]],
                                  (np.isfinite(mixed) & (np.abs(mixed) > 1)).sum(-1))
    # Diving UAVs hit the ground; climbing ones are stopped by the ceiling; wall-seekers by walls.
    dive = ADV["dive"]
    assert info["crash_ground"][:, dive].sum() >= 3 * N
    assert info["terminated"][:, dive].sum() >= 3
    climb = ADV["climb"]
    assert info["fence"][:, climb].any()
    assert np.isclose(pos[:, climb, :, 2].max(), params.ceiling, atol=1e-4)
    for name in ("wall_px", "wall_mx", "wall_py", "wall_my"):
        assert info["fence"][:, ADV[name]].any(), name
    assert np.isclose(pos[:, ADV["wall_mx"], :, 0].min(), 0.0, atol=1e-4)
    assert np.isclose(pos[:, ADV["wall_py"], :, 1].max(), params.arena_size, atol=1e-4)
    # NaN / inf actions are treated as 0: those UAVs hover where they started, never crash, and
    # their episodes are truncated at max_steps.
    prev_pos = ro["prev"].env_state.pos
    for name in ("nan", "inf", "neg_inf"):
        e = ADV[name]
        cont = ~info["episode_done"][:, e]
        np.testing.assert_array_equal(pos[:, e][cont], prev_pos[:, e][cont])
        assert not info["crashed"][:, e].any()
        np.testing.assert_array_equal(np.nonzero(info["truncated"][:, e])[0],
                                      [params.max_steps - 1, 2 * params.max_steps - 1])
