"""Weight-conditioned MAPPO: per-episode ω, the vector critic's GAE, ω as an input at
evaluation, and refusals of bad weights."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import CONFIGS, fresh_state
from jaxuav.host import session as runner
from jaxuav.config import ConfigError, load
from jaxuav.env import AutoResetWrapper
from jaxuav.envs.uav import UAVEnv
from jaxuav.env.conditioning import WeightConditioned, WeightDistribution, check_weights
from jaxuav.evaluation import rollouts
from jaxuav.front import contrasts, fly, parse_grid
from jaxuav.mappo.rollout import rollout
from jaxuav.mappo.trainer import Trainer
from jaxuav.mappo.update import loss_fn, make_batch
from jaxuav.networks import Actor, Critic
from jaxuav.policy import Policy
from jaxuav.registry import make_env


# The episode count of the other evaluation tests: the reference controller's and random
# policy's compiled rollouts of the smoke scenario are then shared through the compile cache.
EPISODES = 16


def smoke(*overrides):
    return load(CONFIGS / "smoke.toml", list(overrides))


# ------------------------------------------------------------------------ the env wrapper
def test_weights_are_constant_within_an_episode_and_redrawn_at_reset():
    env = UAVEnv(num_uavs=2, num_obstacles=1, grid_size=8)
    params = env.default_params.replace(max_steps=5)
    wrapped = AutoResetWrapper(WeightConditioned(env, WeightDistribution()))
    obs, state = wrapped.reset(jax.random.key(0), params)
    step = jax.jit(wrapped.step)
    seen, first_obs = [], obs
    for t in range(15):  # three episodes of 5 steps
        obs_before = obs
        obs, state, reward, _, info = step(jax.random.key(t + 1), state,
                                           jnp.zeros((2, 3)), params)
        w = np.asarray(info["reward_weights"])
        np.testing.assert_allclose(np.asarray(obs_before)[:, -3:], np.broadcast_to(w, (2, 3)))
        np.testing.assert_allclose(float(reward[0]), np.asarray(info["reward_components"][0])
                                   @ w, rtol=1e-5, atol=1e-6)  # the reward is ω-weighted
        assert np.all(w >= 0) and abs(w.sum() - 1) < 1e-5
        seen.append(w)
    seen = np.array(seen).reshape(3, 5, 3)
    np.testing.assert_array_equal(seen, np.repeat(seen[:, :1], 5, axis=1))  # per episode
    assert np.abs(np.diff(seen[:, 0], axis=0)).min() > 1e-3  # and re-drawn at each reset
    assert first_obs.shape == (2, env.obs_size + 3)
    gs = wrapped.global_state(state, params)
    assert gs.shape == (2, env.global_state_size + 3)
    np.testing.assert_allclose(np.asarray(gs)[:, -3:], np.asarray(obs)[:, -3:])


def test_box_distribution_stays_in_its_box():
    box = WeightDistribution("box", low=(0.1, 0.0, 0.5), high=(0.2, 1.0, 0.5))
    w = np.asarray(jax.vmap(lambda k: box.sample(k, 3))(jax.random.split(jax.random.key(0), 500)))
    assert np.all(w >= [0.1, 0.0, 0.5]) and np.all(w <= [0.2, 1.0, 0.5])
    assert w[:, 1].std() > 0.2  # really spread over [0, 1]


def test_a_share_of_episodes_draws_the_corners_and_none_without_it():
    keys = jax.random.split(jax.random.key(0), 4000)
    draw = jax.vmap(lambda d, k: d.sample(k, 3), (None, 0))
    w = np.asarray(draw(WeightDistribution(concentration=0.3, corners=0.25), keys))
    corner = np.isclose(w.max(1), 1.0) & np.isclose(np.sort(w, 1)[:, :2], 0.0).all(1)
    assert 0.22 < corner.mean() < 0.28  # exactly one objective in about a quarter
    counts = np.bincount(w[corner].argmax(1), minlength=3)
    assert counts.min() > 0.25 * corner.sum()  # each corner about a third of them
    assert np.allclose(w.sum(1), 1.0, atol=1e-5) and np.all(w >= 0)
    plain = np.asarray(draw(WeightDistribution(concentration=0.3), keys))
    assert not np.any(plain.max(1) == 1.0)  # a Dirichlet alone never draws one exactly
    # the default draws exactly what it drew before the option existed
    np.testing.assert_array_equal(plain, np.asarray(jax.vmap(lambda k: jax.random.dirichlet(
        k, jnp.full((3,), 0.3, jnp.float32)))(keys)))
    with pytest.raises(ConfigError, match="weights_corners: .* in \\[0, 1\\]"):
        smoke("weights=conditioned", "weights_corners=1.5")
    with pytest.raises(ConfigError, match="weights_corners: .*dirichlet"):
        smoke("weights=conditioned", "weights_distribution=box", "weights_low=[0, 0, 0]",
              "weights_high=[1, 1, 1]", "weights_corners=0.2")


# ---------------------------------------------------------------- the vector critic's GAE
def numpy_gae(rewards, values, next_values, terminated, ends, gamma, lam):
    adv, out = np.zeros_like(values[0]), np.zeros_like(values)
    for t in reversed(range(len(rewards))):
        delta = rewards[t] + gamma * (1 - terminated[t]) * next_values[t] - values[t]
        adv = delta + gamma * lam * (1 - ends[t]) * adv
        out[t] = adv
    return out, out + values


@pytest.fixture(scope="module")
def vector_rollout():
    """A rollout of the vector critic with fixed weights (1, 0.5, 2), episodes of 15 steps
    ending by truncation or termination inside the 64-step rollout."""
    config = smoke("value_head=vector", "env.max_steps=15", "normalize_advantages=false",
                   "env.reward_weights=[1.0, 0.5, 2.0]")
    trainer = Trainer(config)
    state = fresh_state(trainer)
    _, tr, last = jax.jit(lambda s: rollout(trainer.agent, trainer.env, s.params,
                                            trainer.env_params, s.env, s.key,
                                            config.num_steps))(state)
    return config, trainer, state, tr, last


def test_per_component_gae_matches_numpy_including_truncation(vector_rollout):
    config, trainer, _, tr, last = vector_rollout
    assert tr.value.shape == (64, 4, 1, 3) and bool(tr.truncated.any())
    weights = trainer.advantage_weights(tr)
    batch = make_batch(tr, last, config, weights)
    values = np.asarray(tr.value)
    next_values = np.concatenate([values[1:], np.asarray(last)[None]])
    trunc = np.asarray(tr.truncated)[..., None, None]
    next_values = np.where(trunc, np.asarray(tr.final_value), next_values)
    rewards = np.broadcast_to(np.asarray(tr.info["reward_components"])[:, :, None],
                              values.shape)
    flags = [np.broadcast_to(np.asarray(f, np.float32)[..., None, None], values.shape)
             for f in (tr.terminated, tr.episode_end)]
    adv, targets = numpy_gae(rewards, values, next_values, *flags, config.gamma,
                             config.gae_lambda)
    np.testing.assert_allclose(np.asarray(batch.targets), targets, rtol=1e-4, atol=1e-5)
    weighted = adv @ np.array([1.0, 0.5, 2.0])  # (T, E, K): ω·A, eq. 13
    np.testing.assert_allclose(np.asarray(batch.advantages),
                               np.broadcast_to(weighted, (64, 4, 2)), rtol=1e-4, atol=1e-5)


def test_objective_scale_weighs_standardised_components_and_ignores_their_scale(
        vector_rollout):
    # objective_scale="batch": A_ω = Σ_r ω_r A_r / std(A_r), so ω is relative importance, and
    # multiplying one component's rewards (and values) by 100 leaves the advantages alone.
    config, trainer, _, tr, last = vector_rollout
    w = trainer.advantage_weights(tr)
    raw = make_batch(tr, last, config, jnp.eye(3)[0])  # A_time alone, unscaled
    scaled = make_batch(tr, last, config, w, scale_objectives=True)
    parts = np.stack([np.asarray(make_batch(tr, last, config, jnp.eye(3)[r]).advantages)
                      for r in range(3)], -1)[:, :, :1]  # (T, E, 1, R): K = 1, shared value
    expected = (parts / parts.std(axis=(0, 1, 2))) @ np.array([1.0, 0.5, 2.0])
    np.testing.assert_allclose(np.asarray(scaled.advantages),
                               np.broadcast_to(expected, (64, 4, 2)), rtol=1e-4, atol=1e-5)
    assert not np.allclose(np.asarray(scaled.advantages), np.asarray(raw.advantages))
    c = jnp.array([1.0, 100.0, 1.0])
    louder = tr._replace(value=tr.value * c, final_value=tr.final_value * c,
                         info={**tr.info, "reward_components": tr.info["reward_components"] * c})
    np.testing.assert_allclose(
        np.asarray(make_batch(louder, last * c, config, w, scale_objectives=True).advantages),
        np.asarray(scaled.advantages), rtol=1e-3, atol=1e-4)
    with pytest.raises(ConfigError, match="objective_scale: .* needs the vector critic"):
        smoke("objective_scale=batch")


def test_advantage_groups_scale_normalise_and_weigh_each_group_as_its_own_batch(
        vector_rollout):
    # advantage_groups: each group's A_ω = Σ_r ω_r A_r / std_g(A_r), normalised over the
    # group's active agents, then multiplied by 1 / (share_g G), so every group weighs alike.
    config, trainer, _, tr, last = vector_rollout
    config = config.replace(normalize_advantages=True)
    T, E = tr.reward.shape
    groups = np.arange(E)[None, :].repeat(T, 0) % 3  # envs 0, 3: group 0; ...
    groups[: T // 2, 1] = 0  # env 1 starts in group 0: groups of unequal size
    omega = np.asarray(jax.random.dirichlet(jax.random.key(1), jnp.ones(3), (T, E)))
    raw = config.replace(normalize_advantages=False)
    parts = np.stack([np.asarray(make_batch(tr, last, raw, jnp.eye(3)[r]).advantages)
                      for r in range(3)], -1)[:, :, 0]  # (T, E, R): K = 1, every step
    active = np.asarray(tr.active)
    expected = np.zeros(active.shape)
    for g in range(3):
        where = groups == g
        a = (parts / parts[where].std(axis=0)) * omega
        a = np.broadcast_to(a.sum(-1)[..., None], active.shape)
        on = active & where[..., None]
        a = (a - a[on].mean()) / a[on].std()
        expected = np.where(where[..., None], a / (on.sum() / active.sum() * 3), expected)
    got = make_batch(tr, last, config, jnp.asarray(omega), scale_objectives=True,
                     groups=jnp.asarray(groups), num_groups=3).advantages
    np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-3, atol=1e-4)
    # The trainer groups each step by its episode's largest weight.
    grouped = Trainer(smoke("weights=conditioned", "advantage_groups=largest_weight"))
    w = jnp.array([[[0.2, 0.7, 0.1], [0.5, 0.1, 0.4]]])
    out = grouped.advantage_groups(type("Tr", (), {"info": {"reward_weights": w}}))
    assert out["num_groups"] == 3 and out["groups"].tolist() == [[1, 0]]
    with pytest.raises(ConfigError, match="advantage_groups: .* needs weights"):
        smoke("advantage_groups=largest_weight")


def test_fixed_weights_vector_critic_equals_scalar_critic_on_the_actor(vector_rollout):
    # GAE is linear: a scalar critic whose value is ω·V gives the same advantages, so the same
    # actor loss and actor gradients. The critic loss is the sum over components of each
    # component's clipped squared error (the scalar critic: of the weighted sum).
    config, trainer, state, tr, last = vector_rollout
    config = config.replace(normalize_advantages=True)
    scalar_config = config.replace(value_head="scalar")
    scalar_trainer = Trainer(scalar_config)
    scalar_params = {"actor": state.params["actor"],
                     "critic": fresh_state(scalar_trainer).params["critic"]}
    w = jnp.array([1.0, 0.5, 2.0])
    vector = make_batch(tr, last, config, trainer.advantage_weights(tr))
    scalar_tr = tr._replace(value=tr.value @ w, final_value=tr.final_value @ w)
    scalar = make_batch(scalar_tr, last @ w, config)
    np.testing.assert_allclose(np.asarray(vector.advantages), np.asarray(scalar.advantages),
                               rtol=1e-4, atol=1e-5)

    def actor_grads(params, agent, batch, config):
        seq = jax.tree.map(lambda x: x[:16], batch)  # one 16-step sequence per env
        grads, stats = jax.grad(loss_fn, has_aux=True)(params, agent, seq, config)
        return grads["actor"], stats["actor_loss"]

    g_v, l_v = actor_grads(state.params, trainer.agent, vector, config)
    g_s, l_s = actor_grads(scalar_params, scalar_trainer.agent, scalar, scalar_config)
    np.testing.assert_allclose(float(l_v), float(l_s), rtol=1e-5)
    for a, b in zip(jax.tree.leaves(g_v), jax.tree.leaves(g_s)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6)


# ------------------------------------------------------------- ω through FiLM (conditioning)
def test_film_starts_as_the_input_network_and_learns_through_its_own_layers(tmp_path):
    film_config = smoke("weights=conditioned", "conditioning=film")
    film, plain = Trainer(film_config), Trainer(smoke("weights=conditioned"))
    p_film, p_plain = fresh_state(film).params, fresh_state(plain).params
    for net in ("actor", "critic"):
        torso = p_film[net]["params"]["Torso_0"]
        films = {k: v for k, v in torso.items() if k.startswith("FiLM_")}
        assert len(films) == 2  # one per FC layer around the recurrent one
        assert all(not np.any(x) for x in jax.tree.leaves(films))  # scale and shift start at 0
        rest = {k: v for k, v in torso.items() if not k.startswith("FiLM_")}
        plain_torso = p_plain[net]["params"]["Torso_0"]
        assert jax.tree.structure(rest) == jax.tree.structure(plain_torso)
        for a, b in zip(jax.tree.leaves(rest), jax.tree.leaves(plain_torso)):
            np.testing.assert_array_equal(a, b)  # every other parameter as without FiLM

    spec = film.actor_spec()
    assert spec.conditioning == "film" and spec.num_weights == 3
    actor = spec.build()
    n, width = 4, spec.obs_size
    obs = jax.random.normal(jax.random.key(2), (1, n, width))
    hidden, resets = spec.initial_hidden(n), jnp.ones((1, n), bool)

    def mean(params, w):
        x = jnp.concatenate([obs, jnp.broadcast_to(jnp.asarray(w, jnp.float32), (1, n, 3))], -1)
        return actor.apply(params, hidden, x, resets)[0].loc

    grads = jax.grad(lambda p: jnp.sum(mean(p, [0.2, 0.3, 0.5]) ** 2))(p_film["actor"])
    film_grads = [g for k, g in grads["params"]["Torso_0"].items() if k.startswith("FiLM_")]
    assert all(np.any(x) for x in jax.tree.leaves(film_grads))  # they learn from the start

    # With ω's input rows zeroed, ω acts through FiLM alone: the action changes with ω only
    # once the FiLM layers are not zero.
    params = jax.tree.map(lambda x: x, p_film["actor"])
    torso = params["params"]["Torso_0"]
    torso["Dense_0"]["kernel"] = torso["Dense_0"]["kernel"].at[-3:].set(0.0)
    assert np.allclose(mean(params, [1, 0, 0]), mean(params, [0, 0, 1]))
    for k in [k for k in torso if k.startswith("FiLM_")]:
        torso[k]["kernel"] = jax.random.normal(jax.random.key(3), torso[k]["kernel"].shape)
    assert not np.allclose(mean(params, [1, 0, 0]), mean(params, [0, 0, 1]), atol=1e-4)

    policy = Policy(film_config, spec, params)  # a policy file keeps how ω is read
    policy.save(tmp_path / "film.policy")
    again = Policy.from_file(tmp_path / "film.policy")
    assert again.spec == spec
    h, starts = policy.init_hidden(n), jnp.ones(n, bool)
    np.testing.assert_array_equal(
        policy.act(obs[0], h, starts, weights=[0, 0, 1])[0],
        again.act(obs[0], h, starts, weights=[0, 0, 1])[0])


# ------------------------------------------------------ an expert per objective, gated by ω
def _softmax_gate(w):
    return jax.nn.softmax(jnp.asarray(w) / 0.2)


def _coverage_split_gate(w):
    s = jax.nn.sigmoid((w[2] - 0.3) / 0.2)
    return jnp.array([1 - s, s])


def _regions_gate(w):
    s_safety = jax.nn.sigmoid((w[1] - 0.5) / 0.2)
    s_coverage = jax.nn.sigmoid((w[2] - 0.3) / 0.2)
    return jnp.array([s_safety, (1 - s_safety) * s_coverage, (1 - s_safety) * (1 - s_coverage)])


@pytest.mark.parametrize("overrides,gate_of,count", [
    ((), _softmax_gate, 3),  # an expert per objective
    (("expert_split=coverage", "expert_split_at=0.3"), _coverage_split_gate, 2),
    (("expert_regions=safety=0.5,coverage=0.3",), _regions_gate, 3)])
def test_experts_are_whole_networks_mixed_by_the_gate_with_their_own_state(
        tmp_path, overrides, gate_of, count):
    """conditioning=experts: the actor's mean and log std, and the critic's values, are the
    fixed gate's mixture of whole networks (one per objective: softmax(ω / temperature); or
    two split at a weight: sigmoid((ω_r - at) / temperature)), each the plain ("input")
    network with its own parameters and its own slice of the recurrent state."""
    config = smoke("weights=conditioned", "conditioning=experts", "expert_temperature=0.2",
                   *overrides)
    trainer = Trainer(config)
    params = fresh_state(trainer).params
    spec = trainer.actor_spec()
    assert spec.conditioning == "experts" and spec.expert_temperature == 0.2
    n, steps, size = 4, 3, spec.rnn_size
    hidden = tuple(jax.random.normal(jax.random.key(i), h.shape)  # a state mid-episode
                   for i, h in enumerate(spec.initial_hidden(n)))
    assert [h.shape for h in hidden] == [(n, count * size)] * 2  # (h, c) of each, side by side
    obs = jax.random.normal(jax.random.key(5), (steps, n, spec.obs_size))
    critic_size = params["critic"]["params"]["Experts"]["Torso_0"]["Dense_0"]["kernel"].shape[1]
    state = jax.random.normal(jax.random.key(6), (steps, n, critic_size - 3))  # n envs' global
    resets = jnp.zeros((steps, n), bool).at[1, 0].set(True)  # one UAV's episode restarts
    plain = {"actor": Actor(spec.action_size, spec.fc_size, spec.rnn_size, spec.cell,
                            num_weights=3),
             "critic": Critic(spec.fc_size, spec.rnn_size, spec.cell, num_values=3,
                              num_weights=3)}
    experts = {net: [{"params": jax.tree.map(lambda a: a[k], params[net]["params"]["Experts"])}
                     for k in range(count)] for net in plain}
    assert not np.allclose(experts["actor"][0]["params"]["Dense_0"]["kernel"],
                           experts["actor"][1]["params"]["Dense_0"]["kernel"])  # own draws

    for w in ([0.2, 0.3, 0.5], [1.0, 0.0, 0.0]):
        omega = jnp.broadcast_to(jnp.asarray(w), (steps, n, 3))
        x, x_c = jnp.concatenate([obs, omega], -1), jnp.concatenate([state, omega], -1)
        gate = gate_of(jnp.asarray(w))
        dist, new_hidden = spec.build().apply(params["actor"], hidden, x, resets)
        values, _ = trainer.agent.critic.apply(params["critic"], hidden, x_c, resets)
        mean = log_std = value = 0.0
        for k in range(count):
            own = tuple(h[:, k * size:(k + 1) * size] for h in hidden)
            d, h_k = plain["actor"].apply(experts["actor"][k], own, x, resets)
            v, _ = plain["critic"].apply(experts["critic"][k], own, x_c, resets)
            mean, value = mean + gate[k] * d.loc, value + gate[k] * v
            log_std = log_std + gate[k] * jnp.log(d.scale_diag)
            np.testing.assert_allclose(new_hidden[0][:, k * size:(k + 1) * size], h_k[0],
                                       atol=1e-6)
        np.testing.assert_allclose(dist.loc, mean, atol=1e-6)
        np.testing.assert_allclose(jnp.log(dist.scale_diag), log_std, atol=1e-6)
        np.testing.assert_allclose(values, value, atol=1e-5)

    policy = Policy(config, spec, params["actor"])  # a policy file keeps its experts
    policy.save(tmp_path / "experts.policy")
    again = Policy.from_file(tmp_path / "experts.policy")
    assert again.spec == spec and again.init_hidden(n)[0].shape == (n, count * size)
    starts = jnp.ones(n, bool)
    np.testing.assert_array_equal(
        policy.act(obs[0], policy.init_hidden(n), starts, weights=[0, 0, 1])[0],
        again.act(obs[0], again.init_hidden(n), starts, weights=[0, 0, 1])[0])
    with pytest.raises(ConfigError, match="expert_temperature: .* needs a value > 0, got 0"):
        smoke("weights=conditioned", "conditioning=experts", "expert_temperature=0")
    with pytest.raises(ConfigError, match="conditioning: \"experts\" .* needs weights = "):
        smoke("conditioning=experts")
    with pytest.raises(ConfigError, match="expert_split: 'speed' is not a reward component .*"
                                          "allowed: time, safety, coverage"):
        smoke("weights=conditioned", "conditioning=experts", "expert_split=speed")
    with pytest.raises(ConfigError, match="expert_split: splits the experts of conditioning"):
        smoke("weights=conditioned", "expert_split=coverage")
    with pytest.raises(ConfigError, match="expert_regions: 'speed' not a reward component"):
        smoke("weights=conditioned", "conditioning=experts", "expert_regions=speed=0.5")
    with pytest.raises(ConfigError, match="expert_regions: 'safety' is not component=weight"):
        smoke("weights=conditioned", "conditioning=experts", "expert_regions=safety")
    with pytest.raises(ConfigError, match=r"expert_regions: each region's least weight .* \(0, 1\)"):
        smoke("weights=conditioned", "conditioning=experts", "expert_regions=safety=1.5")
    with pytest.raises(ConfigError, match="expert_regions: regions of the experts of "):
        smoke("weights=conditioned", "expert_regions=safety=0.5")


# ------------------------------------------------------------------ conditioned training
@pytest.fixture(scope="module")
def conditioned_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("weights") / "run"
    assert runner.run(smoke("weights=conditioned"), out, progress=False) == 0
    return out


@pytest.mark.slow
def test_conditioned_run_records_and_resumes_exactly(conditioned_run, tmp_path, cli):
    from conftest import final_arrays, metric_rows

    split = tmp_path / "split"
    first = cli("train", "--config", CONFIGS / "smoke.toml", "weights=conditioned", "--out",
                split, "--max-updates", "4", "--no-progress")
    assert first.returncode == 0
    assert cli("train", "--resume", split, "--no-progress").returncode == 0
    assert metric_rows(split) == metric_rows(conditioned_run)
    a, b = final_arrays(conditioned_run, 8), final_arrays(split, 8)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    policy = Policy.load(conditioned_run)
    assert policy.config.weights == "conditioned" and policy.config.vector_critic
    params = fresh_state(Trainer(policy.config)).params
    heads = [x.shape for x in jax.tree.leaves(params["critic"]) if x.ndim == 1]
    assert (3,) in heads  # the critic has one value per reward component
    first_kernel = policy.params["params"]["Torso_0"]["Dense_0"]["kernel"]
    assert first_kernel.shape[0] == make_env(policy.config).obs_size + 3  # reads obs and ω


@pytest.mark.slow
def test_a_grid_of_weights_compiles_once_and_changes_the_policy(conditioned_run):
    policy = Policy.load(conditioned_run)
    env, params = make_env(policy.config), policy.config.env_params()
    grid = parse_grid("3", 3)
    before = rollouts.programs_compiled()
    points = fly(policy, env, params, grid, jax.random.key(7), EPISODES)
    assert rollouts.programs_compiled() - before <= 1
    returns = [p["return"]["mean"] for p in points]
    assert len(set(np.round(returns, 6))) > 1  # each ω weighs the return differently
    obs = jnp.zeros((2, env.obs_size))
    hidden, starts = policy.init_hidden(2), jnp.ones(2, bool)
    a1, _ = policy.act(obs, hidden, starts, weights=[1, 0, 0])
    a2, _ = policy.act(obs, hidden, starts, weights=[0, 0, 1])
    assert not np.allclose(np.asarray(a1), np.asarray(a2))  # ω is an input of the actor


@pytest.mark.slow
def test_evaluate_at_weights_and_refusals(conditioned_run, tmp_path, cli):
    ok = cli("evaluate", conditioned_run, "--weights", "1,1,2", "--episodes", EPISODES,
             "--no-pictures", "--out", tmp_path / "e")
    assert ok.returncode == 0 and "scaled to [0.25, 0.25, 0.5]" in ok.stdout
    r = cli("evaluate", conditioned_run, "--weights", "1,-1,0", "--no-pictures")
    assert r.returncode == 2 and "--weights: weights must be finite, >= 0" in r.stderr
    for bad, says in [("1,2", "expected 3 weights"), ("0,0,0", "not all zero"),
                      ("1,nan,1", "finite"), ("a,b,c", "numbers")]:
        with pytest.raises(ValueError, match=says):
            check_weights(bad, 3)
    r = cli("evaluate", conditioned_run, "--weights-grid", "1")
    assert r.returncode == 2 and "--weights-grid" in r.stderr and ">= 2" in r.stderr
    r = cli("evaluate", conditioned_run, "--weights-grid", "often")
    assert r.returncode == 2 and "--weights-grid" in r.stderr


@pytest.mark.slow
def test_front_of_a_conditioned_run_with_a_fixed_run_beside_it(conditioned_run, tmp_path,
                                                                cli):
    fixed = tmp_path / "fixed"
    assert runner.run(smoke("env.reward_weights=[0.0, 1.0, 0.0]"), fixed, progress=False) == 0
    r = cli("evaluate", fixed, "--weights", "0.2,0.3,0.5", "--no-pictures")
    assert r.returncode == 2 and "fixed weights [0.0, 1.0, 0.0]" in r.stderr
    r = cli("evaluate", fixed, "--weights-grid", "3")
    assert r.returncode == 2 and "conditioned" in r.stderr
    out = tmp_path / "e"
    r = cli("evaluate", conditioned_run, "--weights-grid", "3", "--episodes", EPISODES,
            "--compare", fixed, "--out", out)
    assert r.returncode == 0, r.stderr
    import json

    front = json.loads((out / "pareto" / "front.json").read_text())
    assert len(front["sets"]["conditioned"]) == 6 and len(front["sets"]["fixed"]) == 1
    assert front["sets"]["fixed"][0]["weights"] == [0.0, 1.0, 0.0]
    m = front["measures"]
    assert any(m["conditioned"]["nondominated"]) and m["conditioned"]["hypervolume"] > 0
    for name in ("front_2d.png", "front_3d.png", "front.md", "contrasts.png"):
        assert (out / "pareto" / name).stat().st_size > 0
    # The operator's view: every point flown through the filter too, on the same scenarios,
    # and the behaviour table lists both flights of each ω with what the UAVs did.
    filtered = front["filtered"]
    assert [p["weights"] for p in filtered["conditioned"]] == \
        [p["weights"] for p in front["sets"]["conditioned"]]
    for p in filtered["conditioned"] + filtered["fixed"]:
        assert 0 <= p["shield"]["intervention_rate"] <= 1
        assert p["path_length_m"]["mean"] > 0 and 0 <= p["coverage"]["mean"] <= 1
    assert "shield" not in front["sets"]["conditioned"][0]
    table = (out / "pareto" / "front.md").read_text()
    assert "| time to target s | crashed | at target | path m | filter acted |" in table
    assert table.count("| conditioned | through the filter |") == 6
    assert table.count("| fixed | bare | (0.00, 1.00, 0.00) |") == 1


def test_contrasting_priorities_put_each_objective_first():
    c = contrasts(("time", "safety", "coverage"))
    assert list(c) == ["time first", "safety first", "coverage first"]
    np.testing.assert_allclose(np.stack(list(c.values())),
                               [[0.8, 0.1, 0.1], [0.1, 0.8, 0.1], [0.1, 0.1, 0.8]])
    assert all(abs(w.sum() - 1) < 1e-6 for w in contrasts(("a", "b")).values())


# ---------------------------------------------------------------------------- bad input
def test_check_weights_scales_and_refuses():
    w, notice = check_weights("2,1,1", 3)
    np.testing.assert_allclose(w, [0.5, 0.25, 0.25]) and "sum to 4" in notice
    assert check_weights([0.2, 0.3, 0.5], 3)[1] is None
    with pytest.raises(ValueError, match="expected 3 weights"):
        check_weights([1, 0], 3)


def test_weight_config_keys_are_checked_before_compiling():
    with pytest.raises(ConfigError) as err:
        smoke("weights=sometimes", "weights_concentration=0", "weights_low=[1, 2]")
    text = str(err.value)
    assert "weights: 'sometimes' is not allowed" in text
    assert "weights_concentration: must be > 0" in text
    with pytest.raises(ConfigError, match="weights_low, weights_high: the box needs 3"):
        smoke("weights=conditioned", "weights_distribution=box", "weights_low=[0, 0]",
              "weights_high=[1, 1, 1]")
    with pytest.raises(ConfigError, match="0 <= low <= high"):
        smoke("weights=conditioned", "weights_distribution=box", "weights_low=[0.5, 0, 0]",
              "weights_high=[0.1, 1, 1]")
    with pytest.raises(ConfigError, match="conditioning: \"film\" .* needs weights = "):
        smoke("conditioning=film")
    assert smoke().weights == "fixed" and not smoke().vector_critic  # the default is today's
