"""A world that moves: intruders fly as specified, are seen with their velocity, collide like
obstacles, and the safety filter keeps a UAV clear of one approaching at constant velocity
(and cannot when it is faster than the UAV can fly, the documented limit)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import stored_jit
from jaxuav import registry
from jaxuav.baselines import reference_action
from jaxuav.envs.uav import UAVEnv
from jaxuav.envs.uav.obs_layout import decode_obs
from jaxuav.envs.uav.safety import Shielded

ENV = UAVEnv(num_uavs=2, num_obstacles=1, grid_size=10, num_intruders=1)
PARAMS = ENV.default_params.replace(max_steps=120)
PARKED = [195.0, 5.0, 1.0, 1.0]  # the one building: a tiny cylinder in a far corner
STEP = stored_jit(ENV.step)
RESET = stored_jit(ENV.reset)


def scene(pos, vel, intruder, intruder_vel):
    """Two UAVs at pos (2, 3) m with vel (2, 3) m/s, the intruder cylinder (4,) at
    intruder_vel (2,) m/s; targets far away."""
    _, state = RESET(jax.random.key(0), PARAMS)
    return state.replace(pos=jnp.asarray(pos, jnp.float32), vel=jnp.asarray(vel, jnp.float32),
                         target=jnp.array([[190.0, 100.0, 20.0], [190.0, 180.0, 20.0]]),
                         obstacles=jnp.asarray([PARKED, intruder], jnp.float32),
                         intruder_vel=jnp.asarray([intruder_vel], jnp.float32))


def test_intruders_move_at_constant_velocity_and_bounce_within_their_band():
    env, params = registry.make("UAV-dynamic-v0")
    _, state = stored_jit(env.reset)(jax.random.key(3), params)
    m = env.num_obstacles
    assert state.obstacles.shape == (m + 3, 4) and state.intruder_vel.shape == (3, 2)
    speed = np.linalg.norm(np.asarray(state.intruder_vel), axis=-1)
    assert np.all((speed >= 3.0) & (speed <= 6.0))
    # Crossing: within 30 degrees of the y axis.
    crossing = np.abs(np.asarray(state.intruder_vel)[:, 1])
    assert np.all(crossing >= speed * np.cos(np.deg2rad(30)) - 1e-4)
    step = stored_jit(env.step)
    hold = jnp.zeros((env.num_uavs, 3))
    xs, vs, buildings = [], [], []
    for t in range(300):
        xs.append(np.asarray(state.obstacles[m:]))
        vs.append(np.asarray(state.intruder_vel))
        buildings.append(np.asarray(state.obstacles[:m]))
        _, state, _, _, _ = step(jax.random.key(t), state, hold, params)
    xs, vs = np.stack(xs), np.stack(vs)
    assert np.all(np.stack(buildings) == buildings[0])  # the buildings never move
    np.testing.assert_allclose(np.linalg.norm(vs, axis=-1), speed[None].repeat(300, 0), rtol=1e-5)
    moved = xs[1:, :, :2] - xs[:-1, :, :2]
    straight = np.all(vs[1:] == vs[:-1], axis=-1)  # no bounce in this step
    np.testing.assert_allclose(moved[straight], (vs[:-1] * params.dt)[straight], atol=1e-4)
    assert np.any(~straight), "300 steps at 3-6 m/s cross the arena: some intruder bounced"
    assert np.all((xs[..., 0] >= 55.0 - 1e-3) & (xs[..., 0] <= 145.0 + 1e-3))
    assert np.all((xs[..., 1] >= -1e-3) & (xs[..., 1] <= 200.0 + 1e-3))
    assert np.all(xs[..., 2:] == xs[:1, :, 2:])  # radius and height are the scenario's


def test_an_intruder_is_seen_with_its_velocity_in_an_obstacle_slot():
    state = scene([[100.0, 100.0, 20.0], [20.0, 180.0, 20.0]], np.zeros((2, 3)),
                  [100.0, 130.0, 5.0, 60.0], [0.0, -4.0])
    o = decode_obs(ENV.observe(state, PARAMS), PARAMS, ENV.obs_layout)
    assert bool(o.ob_visible[0, 0])
    np.testing.assert_allclose(o.ob_centre[0, 0], [0.0, 30.0], atol=1e-3)
    np.testing.assert_allclose(o.ob_vel[0, 0], [0.0, -4.0], atol=1e-5)
    np.testing.assert_allclose(o.ob_surface[0, 0], 25.0, atol=1e-3)
    # The range rays see it too: the ray along +y ends at its grown surface.
    ray_up = ENV.num_rays // 4
    np.testing.assert_allclose(o.rays[0, ray_up], 30.0 - 5.0 - PARAMS.uav_radius, atol=1e-3)


def test_an_intruder_crashes_the_uav_it_runs_into_and_no_other():
    # The intruder (radius 5) heads down y at 4 m/s onto UAV 0 hovering 20 m away; UAV 1 is
    # far off its path.
    state = scene([[100.0, 100.0, 20.0], [20.0, 180.0, 20.0]], np.zeros((2, 3)),
                  [100.0, 120.0, 5.0, 60.0], [0.0, -4.0])
    hold = jnp.zeros((2, 3))
    crashed_at = None
    for t in range(12):
        _, state, _, _, info = STEP(jax.random.key(t), state, hold, PARAMS)
        if crashed_at is None and bool(info["crash_intruder"][0]):
            crashed_at = t
    # 20 m minus radius 5 and uav_radius 0.5 at 2 m per step: the 8th step reaches it.
    assert crashed_at == 7
    assert bool(state.crashed[0]) and not bool(state.crashed[1])
    assert not bool(info["crash_obstacle"][0])  # counted as an intruder, not a building


def test_a_fast_step_past_a_moving_intruder_is_a_crash_even_between_steps():
    # The UAV crosses the intruder's path at 12 m/s while it moves: the closest approach in the
    # intruder's frame, not the two end points, decides.
    state = scene([[94.0, 100.0, 20.0], [20.0, 180.0, 20.0]], [[12.0, 0, 0], [0, 0, 0]],
                  [100.0, 101.0, 1.0, 60.0], [0.0, -2.0])
    _, state, _, _, info = STEP(jax.random.key(0), state, jnp.zeros((2, 3)), PARAMS)
    assert bool(info["crash_intruder"][0])


def _fly(env, state, action, steps):
    obs = ENV.observe(state, PARAMS)
    if isinstance(env, Shielded):
        state = env.reset(jax.random.key(0), PARAMS)[1].replace(env_state=state, obs=obs)

    def body(state, k):
        _, state, _, _, info = env.step(k, state, action, PARAMS)
        env_state = getattr(state, "env_state", state)
        gap = jnp.linalg.norm(env_state.pos[0, :2] - env_state.obstacles[1, :2])
        return state, (info["crashed"][0], gap)

    _, (crashed, gap) = jax.lax.scan(body, state, jax.random.split(jax.random.key(1), steps))
    return crashed[-1], jnp.min(gap)


FLY = {False: stored_jit(lambda s, a, n: _fly(ENV, s, a, n), static_argnums=(2,)),
       True: stored_jit(lambda s, a, n: _fly(Shielded(ENV), s, a, n), static_argnums=(2,))}


@pytest.mark.parametrize("speed", [4.0, 8.0])
def test_the_filter_keeps_a_uav_clear_of_an_intruder_approaching_at_constant_velocity(speed):
    """A UAV that wants to hover while an intruder comes straight at it: bare it is hit; through
    the filter (constraint in the intruder's frame) it backs away and keeps its margin."""
    state = scene([[100.0, 100.0, 20.0], [20.0, 180.0, 20.0]], np.zeros((2, 3)),
                  [100.0, 145.0, 5.0, 60.0], [0.0, -speed])
    hold = jnp.zeros((2, 3))
    steps = int(140 / speed)  # the intruder flies 70 m: the UAV has room to back away
    crashed, _ = FLY[False](state, hold, steps)
    assert bool(crashed)
    crashed, closest = FLY[True](state, hold, steps)
    assert not bool(crashed)
    # Its grown surface (5 + 0.5 m) never comes within most of the filter's 1.5 m margin.
    assert float(closest) > 5.0 + PARAMS.uav_radius + 0.5


@pytest.mark.parametrize("offset", [0.0, 2.0])
def test_the_filter_escapes_along_the_wall_from_an_intruder_running_to_it(offset):
    """A UAV hovering at the arena's side wall (y = 0.5 m), an intruder coming straight down
    at it (offset m to the side of its line), which runs to the wall before it turns: backing
    away along the line to its axis points into the wall, so the filter moves the UAV along
    the wall, out of the intruder's path (the case behind most filtered crashes with
    intruders in UAV-dynamic-v0)."""
    state = scene([[100.0, 0.5, 20.0], [20.0, 180.0, 20.0]], np.zeros((2, 3)),
                  [100.0 + offset, 45.0, 5.0, 60.0], [0.0, -5.0])
    hold = jnp.zeros((2, 3))
    crashed, _ = FLY[False](state, hold, 20)
    assert bool(crashed)
    crashed, closest = FLY[True](state, hold, 20)  # 10 s: the intruder reaches the wall
    assert not bool(crashed)
    assert float(closest) > 5.0 + PARAMS.uav_radius


@pytest.mark.parametrize("start, hit", [(145.0, False), (118.0, True)])
def test_an_intruder_faster_than_the_uav_is_dodged_only_if_seen_in_time(start, hit):
    """An intruder closing at 16 m/s, faster than max_speed_h = 12: backing away cannot work,
    but the filter's look-ahead dodges sideways when it sees the intruder 39.5 m off (it
    needs about 7 m sideways, 1.9 s at max_accel from rest, while the intruder flies 30 m);
    seen 12.5 m off (the documented limit), no dodge is fast enough."""
    state = scene([[100.0, 100.0, 20.0], [20.0, 180.0, 20.0]], np.zeros((2, 3)),
                  [100.0, start, 5.0, 60.0], [0.0, -16.0])
    crashed, _ = FLY[True](state, jnp.zeros((2, 3)), 20)
    assert bool(crashed) == hit


@pytest.mark.parametrize("first", [47.0, 53.0])
def test_the_filter_escapes_two_intruders_closing_from_opposite_sides(first):
    """A UAV between two intruders converging head on (the pincer behind most of the filtered
    crashes left in UAV-dynamic-v0 before the look-ahead): the constraints of the two point
    against each other, and projecting onto them cannot escape; the look-ahead moves the UAV
    out of both paths."""
    env = UAVEnv(num_uavs=2, num_obstacles=1, grid_size=10, num_intruders=2)
    params = env.default_params.replace(max_steps=120)
    _, state = stored_jit(env.reset)(jax.random.key(0), params)
    state = state.replace(
        pos=jnp.array([[100.0, 100.0, 20.0], [20.0, 180.0, 20.0]]), vel=jnp.zeros((2, 3)),
        target=jnp.array([[190.0, 100.0, 20.0], [190.0, 180.0, 20.0]]),
        obstacles=jnp.asarray([PARKED, [100.0, 100.0 + first, 5.0, 60.0],
                               [100.0, 100.0 - first, 5.0, 60.0]], jnp.float32),
        intruder_vel=jnp.array([[0.0, -5.0], [0.0, 5.0]]))

    def fly(state, shielded):
        flown = Shielded(env) if shielded else env
        obs = env.observe(state, params)
        s = flown.reset(jax.random.key(0), params)[1].replace(env_state=state, obs=obs) \
            if shielded else state

        def body(s, k):
            _, s, _, _, info = flown.step(k, s, jnp.zeros((2, 3)), params)
            return s, info["crashed"][0]

        return jax.lax.scan(body, s, jax.random.split(jax.random.key(1), 24))[1][-1]

    # fly closes over env and params, which the file's source fixes.
    fly = stored_jit(fly, static_argnums=(1,), name="the pincer")
    assert bool(fly(state, False))
    assert not bool(fly(state, True))


def test_the_reference_controller_reads_intruder_velocities_and_stays_bounded():
    env, params = registry.make("UAV-dynamic-v0")
    obs, _ = stored_jit(env.reset)(jax.random.key(0), params)
    a = stored_jit(lambda o, p: reference_action(o, p, env.obs_layout), name=repr(env))(
        obs, params)
    assert a.shape == (env.num_uavs, 3) and bool(jnp.all(jnp.abs(a) <= 1.0))


def test_an_episode_records_where_the_intruders_flew_and_the_pictures_show_them(tmp_path):
    from jaxuav.baselines import reference_policy
    from jaxuav.envs.uav.replay import write_replay_html
    from jaxuav.envs.uav.viewer import animate_episode, plot_episode
    from jaxuav.evaluation import rollout_episode

    env, params = registry.make("UAV-dynamic-v0", num_obstacles=2)
    params = params.replace(max_steps=30)
    traj, final = rollout_episode(env, reference_policy(env, params), jax.random.key(0), params)
    cylinders = traj["obstacles"]
    assert cylinders.shape == (traj["pos"].shape[0], 2 + 3, 4)
    assert np.all(cylinders[:, :2] == cylinders[:1, :2])  # buildings stand still
    assert np.all(np.abs(np.diff(cylinders[:, 2:, 1], axis=0)) > 0)  # intruders move in y
    assert final.buildings.shape == (2, 4)
    plot_episode(traj, final, params, tmp_path / "t.png")
    animate_episode(traj, final, params, tmp_path / "e.gif", every=10)
    write_replay_html([(traj, final, "episode 0")], params, tmp_path / "r.html")
    assert "intruder 2 (its track" in (tmp_path / "r.html").read_text()
    assert (tmp_path / "t.png").stat().st_size > 0 and (tmp_path / "e.gif").stat().st_size > 0
