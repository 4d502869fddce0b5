"""The UAV world on crazyflow's X500 (`jaxuav.envs.crazyflow`; the extra jaxuav[crazyflow], its
own CI step): it tracks, hovers, reports what it cannot follow, loses a vehicle by cause without
poisoning the others, keeps the env contract, and flies through `evaluate --sim crazyflow`."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("crazyflow")

from conftest import CONFIGS  # noqa: E402
from jaxuav.config import load  # noqa: E402
from jaxuav.env import AutoResetWrapper  # noqa: E402
from jaxuav.envs.crazyflow import CrazyflowUAVEnv, reference_step  # noqa: E402
from jaxuav.envs.uav import UAVEnv  # noqa: E402
from jaxuav.host import session as runner  # noqa: E402

N = 2


@pytest.fixture(scope="module")
def world():
    env = CrazyflowUAVEnv(num_uavs=N, num_obstacles=0)
    return env, env.default_params, jax.jit(env.step)


def fly(world, state, action, steps, params=None):
    """`steps` policy steps of one constant action (N, 3); (state, infos per step)."""
    env, default, step = world
    infos = []
    for k in range(steps):
        _, state, _, _, info = step(jax.random.key(k), state, action, params or default)
        infos.append(jax.device_get(info))
    return state, infos


def test_a_hover_stays_put(world):
    env, params, _ = world
    _, start = env.reset(jax.random.key(0), params)
    state, infos = fly(world, start, jnp.zeros((N, 3)), 20)  # 10 s
    assert np.abs(np.asarray(state.pos - start.pos)).max() < 0.1  # m
    assert max(float(i["tracking_error"].max()) for i in infos) < 0.1
    assert not np.asarray(state.crashed).any()


def test_it_tracks_a_known_reference_within_half_a_metre(world):
    env, params, _ = world
    _, start = env.reset(jax.random.key(1), params)
    action = jnp.tile(jnp.array([[0.375, -0.25, 0.125]]), (N, 1))  # (1.5, -1, 0.5) m/s^2
    state, infos = fly(world, start, action, 8)
    # The reference is the continuous double integrator of the command from the start.
    pos, vel = start.pos, start.vel
    for _ in range(8):
        pos, vel, _ = reference_step(pos, vel, action * params.max_accel, params)
    np.testing.assert_allclose(np.asarray(state.vehicle.ref_pos), np.asarray(pos), atol=1e-3)
    assert np.abs(np.asarray(state.pos - pos)).max() < 0.5
    assert max(float(i["tracking_error"].max()) for i in infos) < 0.5
    assert not any(i["saturated"].any() for i in infos)


def test_the_geofence_brakes_the_reference_and_the_vehicle_stays_inside(world):
    env, params, _ = world
    # The reference alone: at full speed toward a wall 20 m away, full command on.
    pos, vel = jnp.array([[180.0, 100.0, 20.0]]), jnp.array([[12.0, 0.0, 0.0]])
    full = jnp.array([[1.0, 0.0, 0.0]]) * params.max_accel
    for _ in range(12):
        pos1, vel1, _ = reference_step(pos, vel, full, params)
        assert float(vel[0, 0] - vel1[0, 0]) <= params.max_accel * params.dt + 1e-4
        pos, vel = pos1, vel1
    assert float(pos[0, 0]) <= params.arena_size and float(vel[0, 0]) < 0.2
    # Flown: both UAVs pushed into the -x wall from their starts, for 20 s.
    _, start = env.reset(jax.random.key(7), params)
    state, infos = fly(world, start, jnp.tile(jnp.array([[-1.0, 0.0, 0.0]]), (N, 1)), 40)
    assert not any(i["crash_envelope"].any() for i in infos)
    assert not np.asarray(state.crashed).any()
    assert float(np.asarray(state.pos[:, 0]).max()) < 1.0  # it got there, and stopped


def test_a_command_beyond_the_vehicles_thrust_is_reported(world):
    env, params, _ = world
    _, start = env.reset(jax.random.key(2), params)
    # 30 m/s^2 per axis needs |a - g| = 59 m/s^2 of specific thrust; the X500 has 21.3.
    strong = params.replace(max_accel=30.0, max_speed_h=100.0, max_speed_v=100.0)
    _, infos = fly(world, start, jnp.ones((N, 3)), 1, strong)
    assert infos[0]["saturated"].all()
    assert float(infos[0]["tracking_error"].max()) > 1.0  # it falls behind


def test_a_flipped_or_blown_up_vehicle_crashes_by_cause_and_the_others_fly_on(world):
    env, params, step = world
    _, start = env.reset(jax.random.key(3), params)
    sim = start.vehicle.sim
    upside_down = sim.states.quat.at[0, 0].set(jnp.array([1.0, 0.0, 0.0, 0.0]))  # 180 deg
    blown_up = sim.states.vel.at[0, 1].set(jnp.nan)
    state = start.replace(vehicle=start.vehicle.replace(
        sim=sim.replace(states=sim.states.replace(quat=upside_down, vel=blown_up))))
    obs, after, _, _, info = step(jax.random.key(0), state, jnp.zeros((N, 3)), params)
    assert bool(info["crash_flip"][0]) and bool(info["crash_nonfinite"][1])
    assert not info["crash_flip"][1] and not info["crash_nonfinite"][0]
    assert np.asarray(after.crashed).all()
    assert np.isfinite(np.asarray(obs)).all()
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(after.vehicle.sim)
               if jnp.issubdtype(x.dtype, jnp.floating))


def test_the_env_contract_holds(world):
    env, params, step = world
    point_mass = UAVEnv(num_uavs=N, num_obstacles=0)
    obs, state = env.reset(jax.random.key(4), params)
    obs_pm, state_pm = point_mass.reset(jax.random.key(4), params)
    assert obs.shape == obs_pm.shape == (N, env.obs_size)
    np.testing.assert_array_equal(np.asarray(obs), np.asarray(obs_pm))  # same scenario
    action = jnp.full((N, 3), 0.2)
    a = step(jax.random.key(5), state, action, params)
    b = step(jax.random.key(5), state, action, params)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):  # deterministic
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):  # crazyflow's own key
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    _, _, reward, done, info = a
    assert reward.shape == done.shape == (N,) and info["reward_components"].shape == (N, 3)
    assert env == CrazyflowUAVEnv(num_uavs=N, num_obstacles=0) and env != point_mass
    assert env.check_params(params.replace(dt=0.25)) == [
        "dt: this crazyflow world steps 0.5 s per decision, got 0.25"]
    # Auto-reset: a 3-step episode ends and a fresh one starts with fresh vehicles.
    short = params.replace(max_steps=3)
    wrapped = AutoResetWrapper(env)
    obs, ws = wrapped.reset(jax.random.key(6), short)
    wstep = jax.jit(wrapped.step)
    for k in range(3):
        obs, ws, _, done, info = wstep(jax.random.key(k), ws, action, short)
    assert bool(info["episode_done"]) and int(ws.env_state.t) == 0
    np.testing.assert_allclose(np.asarray(ws.env_state.vehicle.sim.states.pos[0]),
                               np.asarray(ws.env_state.pos), atol=1e-6)


def test_unknown_vehicle_or_dynamics_is_refused_by_name():
    with pytest.raises(ValueError, match=r"vehicle: unknown vehicle 'cf2x'; allowed: x500"):
        CrazyflowUAVEnv("cf2x")
    with pytest.raises(ValueError, match=r"dynamics: .*allowed: so_rpy, so_rpy_rotor, "):
        CrazyflowUAVEnv("x500", "first_principles")


def test_the_named_dynamics_are_crazyflows_models_of_the_x500():
    from crazyflow import Drone
    from crazyflow.dynamics.core import supported_dynamics

    from jaxuav.envs.crazyflow import DYNAMICS, VEHICLES

    for name, drone in VEHICLES.items():
        assert set(DYNAMICS[name]) == {str(d) for d in supported_dynamics(Drone(drone))}


def test_evaluate_flies_the_run_on_crazyflow_beside_the_point_mass(tmp_path, cli):
    run_dir = tmp_path / "run"
    assert runner.run(load(CONFIGS / "smoke.toml"), run_dir, progress=False) == 0
    done = cli("evaluate", run_dir, "--episodes", "4", "--no-pictures", "--sim", "crazyflow")
    assert done.returncode == 0, done.stderr[-2000:]
    metrics = json.loads((run_dir / "eval" / "metrics.json").read_text())
    rows = metrics["results"]
    for name in ("policy_mean", "policy_mean_shielded", "reference", "reference_shielded"):
        cf = rows[f"crazyflow_{name}"]
        assert {"crash_rate_flip", "crash_rate_envelope", "crash_rate_nonfinite",
                "tracking_error_m"} <= set(cf)
        assert "crash_rate_flip" not in rows[name]  # the point mass has no such cause
        causes = sum(v["mean"] for k, v in cf.items() if k.startswith("crash_rate_"))
        assert causes == pytest.approx(cf["crash_rate"]["mean"], abs=1e-6)
    assert rows["crazyflow_reference"]["return_minus_reference"]["mean"] == 0.0
    assert metrics["sim"] == "crazyflow" and metrics["vehicle"]["vehicle"] == "x500"
    assert "crazyflow_policy_mean" in done.stdout
