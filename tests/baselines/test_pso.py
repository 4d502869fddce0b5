"""The particle-swarm receding-horizon planner and the state-passing rollouts it flies through."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxuav
from jaxuav.baselines import PSOConfig, plan, plan_return, pso_policy
from jaxuav.baselines.pso import shift
from jaxuav.evaluation import rollout_stats

# Small swarms and short horizons: these tests check the mechanics, not the tuned defaults.
# TINY is shared by the tests that call `plan`, so it compiles once.
TINY = PSOConfig(num_particles=8, iterations=6, horizon=8, knots=2, replan_every=4)
SMALL = PSOConfig(num_particles=16, iterations=4, horizon=16, knots=4, replan_every=4)


@pytest.fixture(scope="module")
def scene():
    env, params = jaxuav.make("UAV-v0", num_uavs=2, num_obstacles=4)
    obs, states = jax.jit(jax.vmap(env.reset, (0, None)))(jax.random.split(jax.random.key(0), 4),
                                                          params)
    return env, params, obs, states


def test_plan_improves_its_objective(scene):
    """The best objective never decreases over iterations, ends above the initial swarm's best,
    and is the objective of the plan returned."""
    env, params, _, states = scene
    state = jax.tree.map(lambda x: x[0], states)
    zero = jnp.zeros((TINY.knots, env.num_uavs, 3))  # as the policy passes it: same compile
    best_plan, best = plan(env, params, state, jax.random.key(1), TINY, zero)
    best = np.asarray(best)
    assert best_plan.shape == (TINY.knots, env.num_uavs, 3)
    assert np.all(np.abs(np.asarray(best_plan)) <= 1.0)
    assert best.shape == (TINY.iterations + 1,)
    assert np.all(np.diff(best) >= 0.0) and best[-1] > best[0] + 1e-3
    # In calm air the gusts are zero, so any model key gives the objective the planner saw.
    again = jax.jit(plan_return, static_argnums=(0, 5))(env, params, state, best_plan,
                                                        jax.random.key(7), TINY)
    np.testing.assert_allclose(float(again), best[-1], rtol=1e-5, atol=1e-6)


def test_pso_flies_uavs_to_targets_without_obstacles():
    env, params = jaxuav.make("UAV-v0", num_uavs=2, num_obstacles=0)
    policy, carry = pso_policy(env, params, SMALL)
    stats = rollout_stats(env, policy, jax.random.key(0), 8, params, carry, with_state=True)
    assert stats["arrivals"].mean() >= 0.9
    assert stats["crashes"].sum() == 0


def test_batched_replanning_equals_one_env_at_a_time(scene):
    """Under vmap the optimiser runs once for the batch (custom batching rule); each env still
    gets what `plan` gives it alone: a fresh plan warm-started from its shifted old plan where
    its clock is due, its old plan otherwise, and zero acceleration at an episode's start
    between two re-planning calls."""
    env, params, obs, states = scene
    policy, carry = pso_policy(env, params, TINY)
    old = jax.random.uniform(jax.random.key(1), (4, *carry.plan.shape), minval=-1, maxval=1)
    clock = jnp.array([4, 5, 8, 6], jnp.int32)  # replan_every 4: due, not, due, not
    states = states.replace(t=jnp.array([4, 5, 8, 0], jnp.int32))  # the last one just started
    done = jnp.zeros((4, env.num_uavs), bool).at[3].set(True)
    keys = jax.random.split(jax.random.key(2), 4)
    action, new = jax.jit(jax.vmap(policy))(keys, obs, type(carry)(old, clock), done, states)
    np.testing.assert_array_equal(new.clock, clock + 1)
    for i in (0, 2):
        state = jax.tree.map(lambda x, i=i: x[i], states)
        alone, _ = plan(env, params, state, keys[i], TINY,
                        shift(old[i], TINY.replan_every, TINY.horizon))
        np.testing.assert_allclose(new.plan[i], alone, atol=1e-6)
        np.testing.assert_allclose(action[i], alone[0], atol=1e-6)
    np.testing.assert_array_equal(new.plan[1], old[1])
    np.testing.assert_array_equal(action[1], old[1][0])  # step 1 of 4 of the first knot
    np.testing.assert_array_equal(new.plan[3], 0.0)
    np.testing.assert_array_equal(action[3], 0.0)


def test_with_state_gives_the_policy_the_state_it_observes():
    """with_state=True passes the raw env's state of the same step: a policy that acts on
    env.observe(state) flies exactly like the same rule acting on obs, on the same scenarios
    and gusts (windy scene), and would dive into the ground if the two ever disagreed."""
    # The smallest shapes (the rule reads only the target vector): the two compiles are cheap.
    env, params = jaxuav.make("UAV-windy-v0", num_uavs=2, num_obstacles=0, grid_size=4,
                              num_neighbours=0, num_obstacles_observed=0, patch_half=0,
                              num_rays=0)

    def fly_to_target(obs):  # a P-controller on the observed vector to the target
        return jnp.clip(obs[:, 6:9] * 4.0, -1.0, 1.0)

    def on_obs(key, obs):
        return fly_to_target(obs)

    def on_state(key, obs, state):
        seen = env.observe(state, params)
        dive = jnp.broadcast_to(jnp.array([0.0, 0.0, -1.0]), obs.shape[:-1] + (3,))
        return jnp.where(jnp.max(jnp.abs(seen - obs)) > 1e-5, dive, fly_to_target(seen))

    plain = rollout_stats(env, on_obs, jax.random.key(3), 8, params)
    stated = rollout_stats(env, on_state, jax.random.key(3), 8, params, with_state=True)
    assert plain["arrivals"].mean() > 0.5
    for name in plain:
        np.testing.assert_allclose(stated[name], plain[name], rtol=1e-6, atol=1e-6, err_msg=name)


def test_config_is_checked():
    with pytest.raises(ValueError, match="multiple of knots"):
        PSOConfig(horizon=10, knots=4)
    with pytest.raises(ValueError, match="replan_every"):
        PSOConfig(horizon=8, knots=4, replan_every=9)


def test_the_swarm_grows_with_the_team_and_nothing_else_changes():
    # 6 particles per UAV, as tuned at 4 UAVs (24 for 24 plan dimensions); the rest stays.
    tuned = PSOConfig()
    assert tuned.for_team(4) == tuned
    assert [tuned.for_team(n).num_particles for n in (1, 2, 6, 8)] == [6, 12, 36, 48]
    assert tuned.for_team(8).iterations == tuned.iterations and \
        tuned.for_team(8).horizon == tuned.horizon
    assert PSOConfig(num_particles=2).for_team(1).num_particles == 2  # a swarm of 2 at least


def test_pso_flies_through_the_safety_filter_planning_on_the_bare_state():
    from jaxuav import config as jconfig
    from jaxuav.experiments.cells import planner_stats

    config = jconfig.load("smoke", ["env.num_uavs=2", "env.num_obstacles=4"])
    bare, _, _ = planner_stats("pso", config, 4, 0, False, SMALL)
    filtered, flown, _ = planner_stats("pso", config, 4, 0, True, SMALL)
    assert type(flown).__name__ == "Shielded"
    assert filtered["flying_steps"].sum() > 0 and "shield_steps" not in bare
    assert 0 <= filtered["shield_steps"].sum() <= filtered["flying_steps"].sum()
    # The same scenarios: each episode starts where the bare planner's did.
    assert filtered["return"].shape == bare["return"].shape == (4,)
