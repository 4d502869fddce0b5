"""One hand-built state per mechanic: collisions, obstacles, ground, arrival, coverage, geofence,
separation, action sanitising, reward weights, termination and truncation."""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp



from uav_fixtures import *  # noqa: F401,F403  (the module's fixtures)
from uav_helpers import *  # noqa: F401,F403

# ------------------------------------------------------------------ hand-built mechanics
def test_uav_collision_both_crash_far_one_does_not(J, scene, params):
    s = scene(pos={0: [100, 100, 30], 1: [101, 100, 30]})
    out = do_step(J, s, params)
    np.testing.assert_array_equal(out.info["crash_uav"], [True, True, False, False])
    np.testing.assert_array_equal(out.info["crashed"], [True, True, False, False])
    assert not out.info["crash_ground"].any() and not out.info["crash_obstacle"].any()
    np.testing.assert_array_equal(out.done, [True, True, False, False])
    assert not out.info["terminated"] and not out.info["truncated"]
    # r_safety = -(separation_penalty * (1 - 1/10) + crash_penalty * 2) / N; paid once.
    r_time, r_safety, _ = out.info["reward_components"][0]
    np.testing.assert_allclose(r_safety, -(0.05 * 0.9 + 2.0 * 2) / N, rtol=1e-5)
    np.testing.assert_allclose(r_time, -0.005 * 4 / N, rtol=1e-5)
    throttle = np.zeros((N, 3))
    throttle[:2] = 1.0  # full throttle for the crashed pair; the others hover
    out2 = do_step(J, out.state, params, action=throttle)
    r_time2, r_safety2, _ = out2.info["reward_components"][0]
    np.testing.assert_allclose(r_safety2, 0.0, atol=1e-6)  # crash penalty is not paid again
    np.testing.assert_allclose(r_time2, -0.005 * 2 / N, rtol=1e-5)
    np.testing.assert_array_equal(out2.s.pos[:2], out.s.pos[:2])  # crashed UAVs stay put
    assert np.all(out2.s.vel[:2] == 0.0)
    assert not out2.info["crash_uav"].any()  # crashed UAVs are not collided with again


def test_uav_collision_by_closest_approach_within_a_step(J, scene, params):
    """Two UAVs that fly through each other in one step (end 6 m apart) still collide."""
    s = scene(pos={0: [100, 100, 30], 1: [106, 100, 30]}, vel={0: [12, 0, 0], 1: [-12, 0, 0]})
    out = do_step(J, s, params)
    np.testing.assert_allclose(out.s.pos[0, 0], 106.0, atol=1e-4)  # they did swap places
    np.testing.assert_array_equal(out.info["crash_uav"], [True, True, False, False])


def test_obstacle_crash_and_overflying_a_low_obstacle(J, scene, params):
    obstacles = {0: [100, 100, 10, 50], 1: [100, 40, 10, 20]}
    s = scene(pos={0: [110.3, 100, 30],  # inside radius + uav_radius (10.5)
                   1: [100, 89.2, 30],  # 10.8 m from the axis: just outside
                   2: [100, 40, 25],  # above the 20 m obstacle
                   3: [100, 45, 15]},  # inside the low obstacle, below its top
              obstacles=obstacles)
    out = do_step(J, s, params)
    np.testing.assert_array_equal(out.info["crash_obstacle"], [True, False, False, True])
    np.testing.assert_array_equal(out.info["crashed"], [True, False, False, True])
    assert not out.info["crash_ground"].any() and not out.info["crash_uav"].any()
    np.testing.assert_array_equal(
        out.info["crashed"], inside_grown_cylinders(out.s.pos, out.s.obstacles, 0.5))


def test_obstacle_crash_when_a_step_cuts_through_a_corner(J, scene, params):
    # Both ends of the step are outside the grown cylinder (radius 8.5 + 0.5 = 9 m), but the
    # straight path between them passes 8.5 m from its axis: a crash. The same step above the
    # cylinder's top is safe.
    obstacles = {0: [100, 100, 8.5, 40.0]}
    s = scene(pos={0: [97, 108.5, 20], 1: [97, 108.5, 45]},
              vel={0: [12, 0, 0], 1: [12, 0, 0]}, obstacles=obstacles)
    out = do_step(J, s, params)
    np.testing.assert_array_equal(out.info["crash_obstacle"][:2], [True, False])
    # The same step with the axis 1 m further away passes 9.5 m from it: no crash, so it is
    # the path, not an end of the step, that cut the corner above.
    clear = do_step(J, scene(pos={0: [97, 108.5, 20]}, vel={0: [12, 0, 0]},
                             obstacles={0: [100, 99, 8.5, 40.0]}), params)
    assert not clear.info["crash_obstacle"][0]


def test_obstacle_slots_rank_tall_obstacles_before_ones_flown_over(J, scene, params, env):
    # UAV 0 at 30 m: a low (10 m) cylinder right below it, a tall one 30 m away. The tall one
    # takes the first slot even though the low one is nearer.
    obstacles = {0: [60, 40, 8, 10], 1: [40, 80, 5, 60]}
    s = scene(pos={0: [60, 40, 30]}, obstacles=obstacles)
    obs = np.asarray(env.observe(s, params))
    lay = env.obs_layout
    slots = lay.obstacle_fields(lay.decode(obs[0]).obstacles)
    radius = float(params.sensing_radius)
    np.testing.assert_array_equal(slots.visible[:2], [1, 1])  # both visible
    assert slots.radius[0] * radius == pytest.approx(5.0, abs=1e-4)  # the tall one (r 5) first
    assert slots.radius[1] * radius == pytest.approx(8.0, abs=1e-4)  # the low one after it
    assert slots.surface[1] < slots.surface[0]  # although nearer (negative: the UAV is over it)


def test_ground_crash(J, scene, params):
    s = scene(pos={0: [100, 100, 0.5], 1: [60, 100, 3.0]}, vel={0: [0, 0, -4], 1: [0, 0, -4]})
    out = do_step(J, s, params)
    np.testing.assert_array_equal(out.info["crash_ground"], [True, False, False, False])
    np.testing.assert_array_equal(out.info["crashed"], [True, False, False, False])
    assert not out.info["fence"][0], "the ground is a crash, not a geofence contact"
    np.testing.assert_allclose(out.s.pos[0], [100, 100, 0.0], atol=1e-5)  # clamped, in the box
    np.testing.assert_allclose(out.s.pos[1], [60, 100, 1.0], atol=1e-5)
    assert np.all(out.s.vel[0] == 0.0)
    p0, p1 = np.asarray(s.pos, np.float64), out.s.pos.astype(np.float64)
    tgt = np.asarray(s.target, np.float64)
    progress = np.linalg.norm(tgt - p0, axis=-1) - np.linalg.norm(tgt - p1, axis=-1)
    np.testing.assert_allclose(out.info["reward_components"][0, 1],
                               (0.01 * progress.sum() - 2.0) / N, rtol=1e-5, atol=1e-7)
    out2 = do_step(J, out.state, params, action=np.tile([0.0, 0.0, 1.0], (N, 1)))
    np.testing.assert_array_equal(out2.s.pos[0], out.s.pos[0])  # a crashed UAV stays put


def test_arrival_once_bonus_once_and_stays_put(J, scene, params):
    s = scene(pos={0: [147, 100, 30],  # 3 m from its target
                   1: [146.9, 44.5, 30]},  # passes 4.5 m from its target during the step
              vel={1: [12, 0, 0]},
              target={0: [150, 100, 30], 1: [150, 40, 30]})
    out = do_step(J, s, params)
    # Its target 1 m further from the path (5.5 m at the closest): it does not arrive, so the
    # arrival above was found along the segment, not at an end of it.
    wide = do_step(J, scene(pos={1: [146.9, 44.5, 30]}, vel={1: [12, 0, 0]},
                            target={1: [150, 39, 30]}), params)
    assert not wide.info["arrived_now"][1]
    np.testing.assert_array_equal(out.info["arrived_now"], [True, True, False, False])
    np.testing.assert_array_equal(out.info["arrived"], [True, True, False, False])
    assert not out.info["crashed"].any()
    np.testing.assert_array_equal(out.done, [True, True, False, False])
    np.testing.assert_allclose(out.info["reward_components"][0, 0],
                               (-0.005 * 4 + 1.0 * 2) / N, rtol=1e-5)
    assert np.all(out.s.vel[:2] == 0.0)  # it lands: stops
    # Next step, full throttle: arrived UAVs do not move and the bonus is not paid again.
    out2 = do_step(J, out.state, params, action=np.ones((N, 3)))
    np.testing.assert_array_equal(out2.s.pos[:2], out.s.pos[:2])
    assert np.all(out2.s.vel[:2] == 0.0)
    assert not out2.info["arrived_now"].any()
    np.testing.assert_array_equal(out2.info["arrived"], [True, True, False, False])
    np.testing.assert_allclose(out2.info["reward_components"][0, 0], -0.005 * 2 / N, rtol=1e-5)


@pytest.mark.parametrize("status", ["arrived", "crashed"])
def test_stopped_uav_leaves_play(J, scene, params, status, env):
    """An arrived / crashed UAV is not collided with, does not cover, is not penalised for
    separation and is not visible to others."""
    stopped = {status: {0: True}}
    s = scene(pos={0: [100, 100, 30], 1: [101, 100, 30]}, **stopped)
    out = do_step(J, s, params)
    assert not out.info["crashed"][1:].any()
    np.testing.assert_allclose(out.info["reward_components"][0, 1], 0.0, atol=1e-7)
    assert np.all(env.obs_layout.decode(out.obs[1]).neighbours == 0.0)
    # Coverage: the stopped UAV hovers 30 m over uncovered ground; the others sit 1 m above cell
    # corners, so their footprints (1 m) contain no cell centre. Nothing gets covered.
    s = scene(pos={0: [105, 105, 30], 1: [20, 20, 1], 2: [60, 20, 1], 3: [20, 60, 1]},
              covered=False, **stopped)
    out = do_step(J, s, params)
    assert not out.s.covered.any()
    assert out.info["reward_components"][0, 2] == 0.0


@pytest.mark.parametrize("z, expected_cells", [(5.0, 1), (12.0, 5), (40.0, 9)])
def test_coverage_new_cells_paid_once(J, scene, params, env, z, expected_cells):
    """A UAV over (105, 105) covers the cells whose centre is within min(z, 15) m; paid once."""
    g = env.grid_size
    others = {1: [20, 20, 1], 2: [60, 20, 1], 3: [20, 60, 1]}  # footprints contain no centre
    s = scene(pos={0: [105, 105, z], **others}, covered=False)
    out = do_step(J, s, params)
    expected = footprint_cells(out.s.pos[0], params, g)
    assert expected.sum() == expected_cells
    np.testing.assert_array_equal(out.s.covered, expected)
    np.testing.assert_allclose(out.info["reward_components"][0, 2], expected_cells / g ** 2,
                               rtol=1e-6)
    np.testing.assert_allclose(out.info["coverage"], expected_cells / g ** 2, rtol=1e-6)
    out2 = do_step(J, out.state, params)  # hovering over the same cells pays nothing
    assert out2.info["reward_components"][0, 2] == 0.0
    np.testing.assert_array_equal(out2.s.covered, expected)


def test_coverage_shared_cells_paid_once(J, scene, params, env):
    g = env.grid_size
    s = scene(pos={0: [105, 105, 12], 1: [115, 105, 12], 2: [20, 20, 1], 3: [20, 60, 1]},
              covered=False)
    out = do_step(J, s, params)
    union = footprint_cells(out.s.pos[:2], params, g)
    assert union.sum() == 8  # 5 + 5 cells, 2 of them seen by both UAVs
    np.testing.assert_array_equal(out.s.covered, union)
    np.testing.assert_allclose(out.info["reward_components"][0, 2], 8 / g ** 2, rtol=1e-6)


def test_coverage_matches_reference_at_random_positions(J, scene, params, env):
    """Random positions (edges and corners included) and footprint params: the new coverage
    map equals the NumPy reference and r_coverage counts each new cell once."""
    g = env.grid_size
    rng = np.random.default_rng(5)
    variants = [params, params.replace(footprint_cap=40.0),
                params.replace(footprint_slope=0.5, footprint_cap=9.0)]
    for i in range(30):
        p = variants[i % 3]
        assert env.check_params(p) == []
        while True:
            pos = np.column_stack([rng.uniform(0, 200, N), rng.uniform(0, 200, N),
                                   rng.uniform(1, 59, N)])
            if i % 5 == 0:
                pos[0, :2] = rng.choice([0.0, 200.0], 2)  # a corner
            d = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(N) * 1e3
            if d.min() > p.safe_distance:
                break
        covered = rng.random((g, g)) < 0.3
        out = do_step(J, scene(pos=pos, covered=covered), p)
        assert not out.info["crashed"].any()
        expected = covered | footprint_cells(out.s.pos, p, g)
        np.testing.assert_array_equal(out.s.covered, expected, err_msg=f"case {i}")
        np.testing.assert_allclose(out.info["reward_components"][0, 2],
                                   (expected.sum() - covered.sum()) / g ** 2, rtol=1e-6)


WALLS = {  # name: (position, velocity, action pushing into the wall, axis, wall value)
    "x_max": ([199, 100, 30], [10, 5, 0], [1, 0, 0], 0, 200.0),
    "x_min": ([1, 100, 30], [-10, 5, 0], [-1, 0, 0], 0, 0.0),
    "y_max": ([100, 199, 30], [5, 10, 0], [0, 1, 0], 1, 200.0),
    "y_min": ([100, 1, 30], [5, -10, 0], [0, -1, 0], 1, 0.0),
    "ceiling": ([100, 100, 59], [5, 0, 4], [0, 0, 1], 2, 60.0),
}


@pytest.mark.parametrize("wall", list(WALLS))
def test_geofence_clamps_stops_and_penalises(J, scene, params, wall):
    pos, vel, push, axis, value = WALLS[wall]
    s = scene(pos={0: pos}, vel={0: vel})
    out = do_step(J, s, params)
    expected = np.asarray(pos, float) + 0.5 * np.asarray(vel, float)
    expected[axis] = value
    np.testing.assert_allclose(out.s.pos[0], expected, atol=1e-4)
    expected_vel = np.asarray(vel, float)
    expected_vel[axis] = 0.0
    np.testing.assert_allclose(out.s.vel[0], expected_vel, atol=1e-5)
    np.testing.assert_array_equal(out.info["fence"], [True, False, False, False])
    assert not out.info["crashed"].any()
    p0, p1 = np.asarray(s.pos[0], float), out.s.pos[0].astype(float)
    tgt = np.asarray(s.target[0], float)
    progress = np.linalg.norm(tgt - p0) - np.linalg.norm(tgt - p1)
    np.testing.assert_allclose(out.info["reward_components"][0, 1],
                               (0.01 * progress - 0.05) / N, rtol=1e-5, atol=1e-7)
    # Pushing on into the wall: still clamped, still a contact, penalised again.
    action = np.zeros((N, 3))
    action[0] = push
    out2 = do_step(J, out.state, params, action=action)
    assert np.isclose(out2.s.pos[0, axis], value, atol=1e-4)
    assert out2.s.vel[0, axis] == 0.0
    np.testing.assert_array_equal(out2.info["fence"], [True, False, False, False])
    assert out2.info["reward_components"][0, 1] < 0.0
    # A hovering UAV touching nothing gets no geofence contact.
    assert not do_step(J, scene(), params).info["fence"].any()


def test_separation_penalty_between_safe_and_collision_distance(J, scene, params):
    cases = [  # UAV positions 0..2 along x, expected sum of max(0, 1 - d / 10) over pairs
        ([[100, 100, 30], [106, 100, 30]], 0.4),
        ([[100, 100, 30], [112, 100, 30]], 0.0),
        ([[100, 100, 30], [106, 100, 30], [112, 100, 30]], 0.8),
        ([[100, 100, 30], [100, 100, 37], [100, 104, 30]], 0.3 + 0.6 + (1 - np.hypot(7, 4) / 10)),
    ]
    for pos, closeness in cases:
        out = do_step(J, scene(pos=dict(enumerate(pos))), params)
        assert not out.info["crashed"].any()
        np.testing.assert_allclose(out.info["reward_components"][0, 1],
                                   -0.05 * closeness / N, rtol=1e-5, atol=1e-8)
        d = np.linalg.norm(np.asarray(pos)[:, None] - np.asarray(pos)[None], axis=-1)
        np.testing.assert_allclose(out.info["min_separation"],
                                   d[np.triu_indices(len(pos), 1)].min(), rtol=1e-5)


def test_obstacle_proximity_penalty_below_the_top_only(J, scene, params):
    # Cylinder radius 10 (grown by 0.5): UAV 0 hovers with a 3 m gap beside it below the top,
    # UAV 1 with the same gap above the top of a low one, UAV 2 with a gap 2 m more than the
    # obstacle safe distance.
    safe = float(params.obstacle_safe_distance)
    obstacles = {0: [100, 100, 10, 50], 1: [40, 100, 10, 20], 2: [140, 100, 10, 50]}
    s = scene(pos={0: [113.5, 100, 30], 1: [53.5, 100, 30], 2: [152.5 + safe, 100, 30],
                   3: [100, 180, 30]}, obstacles=obstacles)
    out = do_step(J, s, params)
    assert not out.info["crashed"].any()
    expected = -float(params.obstacle_penalty) * (1 - 3.0 / safe) / N
    np.testing.assert_allclose(out.info["reward_components"][0, 1], expected, rtol=1e-4)


def test_nonfinite_and_out_of_range_actions(J, scene, params):
    s = scene(pos={0: [100, 100, 30]}, vel={1: [3, 0, 1]})
    action = np.array([[np.nan, 0.2, 0.0],
                       [np.inf, -np.inf, np.nan],
                       [2.0, -5.0, 0.5],
                       [1e30, 0.3, -1.0]], np.float32)
    out = do_step(J, s, params, action=action)
    np.testing.assert_array_equal(out.info["action_nonfinite"], [1, 3, 0, 0])
    np.testing.assert_array_equal(out.info["action_clipped"], [0, 0, 2, 1])
    assert out.info["action_nonfinite"].dtype == np.int32
    for leaf in jax.tree.leaves(out.s) + [out.obs, out.reward]:
        assert np.all(np.isfinite(np.asarray(leaf, float)))
    clean = np.array([[0, 0.2, 0], [0, 0, 0], [1, -1, 0.5], [1, 0.3, -1]], np.float32)
    ref = do_step(J, s, params, action=clean)
    assert_trees_close(ref.s, out.s, what="state")
    np.testing.assert_array_equal(ref.obs, out.obs)
    np.testing.assert_array_equal(ref.reward, out.reward)
    assert ref.info["action_nonfinite"].sum() == 0 and ref.info["action_clipped"].sum() == 0


@given(hnp.arrays(np.float32, (N, 3),
                  elements=st.floats(width=32, allow_nan=True, allow_infinity=True)))
@settings(max_examples=60)
def test_action_sanitising_property(J, scene, params, action):
    """Any float32 action: counted as documented, equivalent to the sanitised action."""
    s = scene(pos={0: [100, 100, 30]}, vel={1: [3, -2, 1]})
    out = do_step(J, s, params, action=action)
    finite = np.isfinite(action)
    np.testing.assert_array_equal(out.info["action_nonfinite"], (~finite).sum(-1))
    np.testing.assert_array_equal(out.info["action_clipped"],
                                  (finite & (np.abs(action) > 1)).sum(-1))
    clean = np.clip(np.where(finite, action, 0.0), -1.0, 1.0)
    ref = do_step(J, s, params, action=clean)
    assert_trees_close(ref.s, out.s, what="state")
    assert np.all(np.isfinite(out.obs)) and np.all(np.isfinite(out.reward))


def test_dynamics_semi_implicit_euler_with_speed_limits(J, scene, params):
    s = scene(pos={0: [100, 100, 30], 1: [60, 100, 30]},
              vel={0: [1.0, 2.0, 0.5], 1: [12.0, 0.0, 3.9]})
    action = np.zeros((N, 3), np.float32)
    action[0] = [0.5, -0.25, 0.1]
    action[1] = [1.0, 1.0, 1.0]
    out = do_step(J, s, params, action=action)
    v0 = np.array([1.0, 2.0, 0.5]) + 4.0 * np.array([0.5, -0.25, 0.1]) * 0.5
    np.testing.assert_allclose(out.s.vel[0], v0, rtol=1e-5)
    np.testing.assert_allclose(out.s.pos[0], np.array([100, 100, 30]) + v0 * 0.5, rtol=1e-6)
    vh = np.array([14.0, 2.0]) * 12.0 / np.hypot(14.0, 2.0)  # horizontal norm limited to 12
    np.testing.assert_allclose(out.s.vel[1], [vh[0], vh[1], 4.0], rtol=1e-5)
    # A different speed limit is data: the same compiled step obeys it.
    out = do_step(J, s, params.replace(max_speed_h=5.0, max_speed_v=1.0), action=action)
    np.testing.assert_allclose(np.hypot(*out.s.vel[1, :2]), 5.0, rtol=1e-5)
    np.testing.assert_allclose(out.s.vel[1, 2], 1.0, rtol=1e-6)


def test_weighted_reward_and_changing_weights_does_not_retrace(J, scene, params, env):
    g = env.grid_size
    s = scene(pos={0: [105, 105, 12], 1: [111, 105, 13], 2: [60, 20, 1], 3: [20, 60, 1]},
              vel={0: [2, 0, 0]}, covered=False)
    do_step(J, s, params)  # warm up (compiles at most once)
    programs = set(J.step.keys)
    rewards = []
    for w in ([1.0, 1.0, 1.0], [0.0, 0.0, 1.0], [2.0, -1.0, 0.5], [0.0, 0.0, 0.0], [10, 3, 100]):
        out = do_step(J, s, params.replace(reward_weights=jnp.asarray(w, jnp.float32)))
        comps = out.info["reward_components"]
        assert comps.shape == (N, 3) and np.all(comps == comps[:1])
        np.testing.assert_allclose(out.reward, np.full(N, comps[0] @ np.asarray(w)), rtol=1e-5,
                                   atol=1e-8)
        rewards.append(out.reward[0])
    assert J.step.keys == programs, "changing reward_weights retraced step"
    assert len(set(np.round(rewards, 7))) == 5
    # The components themselves follow the documented formulas.
    p0, p1 = np.asarray(s.pos, float), out.s.pos.astype(float)
    tgt = np.asarray(s.target, float)
    progress = np.linalg.norm(tgt - p0, axis=-1) - np.linalg.norm(tgt - p1, axis=-1)
    sep = np.linalg.norm(p1[0] - p1[1])
    assert 2.0 < sep < 10.0
    cells = footprint_cells(p1, params, g).sum()
    np.testing.assert_allclose(comps[0], [-0.005,
                                          (0.01 * progress.sum() - 0.05 * (1 - sep / 10)) / N,
                                          cells / g ** 2], rtol=1e-5, atol=1e-8)


def test_progress_in_time_moves_the_progress_term_and_keeps_the_default_sum(J, scene, params):
    """progress_in_time counts progress toward the target in r_time instead of r_safety: the
    components change by exactly that term, their sum (the default weights' reward) does not,
    and the same compiled step serves both (it is data)."""
    s = scene(pos={0: [105, 105, 12], 1: [111, 105, 13]}, vel={0: [2, 0, 0], 1: [0, 3, 1]})
    before = do_step(J, s, params)
    programs = set(J.step.keys)
    after = do_step(J, s, params.replace(progress_in_time=True))
    assert J.step.keys == programs, "progress_in_time retraced step"
    p0, p1 = np.asarray(s.pos, float), before.s.pos.astype(float)
    tgt = np.asarray(s.target, float)
    term = 0.01 * (np.linalg.norm(tgt - p0, axis=-1) - np.linalg.norm(tgt - p1, axis=-1)).sum() / N
    assert abs(term) > 1e-3  # the hand-built step does make progress
    moved = after.info["reward_components"][0] - before.info["reward_components"][0]
    np.testing.assert_allclose(moved, [term, -term, 0.0], rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(after.reward, before.reward, rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(after.s.pos, before.s.pos)


def test_termination_when_no_uav_flies(J, scene, params):
    s = scene(pos={3: [100, 100, 0.5]}, vel={3: [0, 0, -4]}, arrived={0: True, 1: True},
              crashed={2: True}, t=10)
    out = do_step(J, s, params)
    assert out.info["terminated"] and not out.info["truncated"]
    assert out.done.all()
    out = do_step(J, scene(crashed={2: True}, t=10), params)
    assert not out.info["terminated"] and not out.info["truncated"]
    np.testing.assert_array_equal(out.done, [False, False, True, False])


@pytest.mark.parametrize("max_steps", [200, 7])
def test_truncation_exactly_at_max_steps(J, scene, params, max_steps):
    p = params.replace(max_steps=max_steps)
    out = do_step(J, scene(t=max_steps - 2), p)
    assert int(out.s.t) == max_steps - 1
    assert not out.info["truncated"] and not out.info["terminated"] and not out.done.any()
    time_left = J.env.obs_layout.decode  # the observation's layout, defined once
    np.testing.assert_allclose(time_left(out.obs).time_left, 1.0 / max_steps, rtol=1e-5)
    out = do_step(J, out.state, p)
    assert int(out.s.t) == max_steps
    assert out.info["truncated"] and not out.info["terminated"]
    assert out.done.all()
    np.testing.assert_allclose(time_left(out.obs).time_left, 0.0, atol=1e-7)
