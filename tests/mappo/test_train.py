"""Trainer correctness: PPO ratio, recurrent resets, critic inputs, compile-once, determinism."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import CONFIGS, fresh_state, updates
from jaxuav.algorithms import make_algorithm
from jaxuav.config import ConfigError, load
from jaxuav.env import MultiAgentEnv
from jaxuav.envs.rendezvous import RendezvousEnv
from jaxuav.envs.uav import UAVEnv
from jaxuav.networks import RecurrentCore, initial_hidden
from jaxuav.networks.recurrent import stack_frames
from jaxuav.policy import Policy
from jaxuav.registry import make_env
from jaxuav.train import Trainer, make_train

SMOKE = CONFIGS / "smoke.toml"


def smoke(*overrides):
    return load(SMOKE, list(overrides))


def test_separate_gradient_clipping_is_an_optimizer_per_network():
    """grad_clip "separate": the actor's and the critic's gradients each clipped to
    max_grad_norm on its own, then Adam: step for step what two optimizers (one per network,
    as MAPPO's reference code and JaxMARL's MAPPO have) give; "joint" clips them together,
    so a large critic gradient shrinks the actor's step, and differs."""
    import optax

    from jaxuav.mappo.trainer import make_optimizer

    overrides = ["max_grad_norm=0.5", "anneal_lr=false", "lr=0.01"]
    params = {"actor": {"w": jnp.zeros(3)}, "critic": {"w": jnp.zeros(2), "b": jnp.zeros(())}}
    keys = jax.random.split(jax.random.key(0), 5)
    grads = [{"actor": {"w": 0.1 * jax.random.normal(k, (3,))},
              "critic": {"w": 20.0 * jax.random.normal(k, (2,)), "b": jnp.float32(5.0)}}
             for k in keys]

    def run(opt, params, grads):
        state, out = opt.init(params), []
        for g in grads:
            update, state = opt.update(g, state, params)
            params = optax.apply_updates(params, update)
            out.append(params)
        return out

    each = optax.chain(optax.clip_by_global_norm(0.5), optax.adam(0.01, eps=1e-5))
    per_network = {k: run(each, params[k], [g[k] for g in grads]) for k in params}
    separate = run(make_optimizer(smoke(*overrides, "grad_clip=separate")), params, grads)
    joint = run(make_optimizer(smoke(*overrides)), params, grads)
    for t in range(len(grads)):
        for k in params:
            for name in params[k]:
                np.testing.assert_allclose(separate[t][k][name], per_network[k][t][name],
                                           rtol=1e-6)
    assert not np.allclose(joint[-1]["actor"]["w"], separate[-1]["actor"]["w"], rtol=1e-3)


@pytest.mark.parametrize("cell,rnn,chunk,extra", [
    # (With rnn=none the cell is unused: one such case covers both cells.)
    # The quick loop keeps the default architecture and the conditioned case; the other
    # architectures, a compile each, run in the full suite.
    ("lstm", "both", 0, ()),
    pytest.param("gru", "both", 0, (), marks=pytest.mark.slow),
    pytest.param("lstm", "none", 0, (), marks=pytest.mark.slow),
    pytest.param("lstm", "both", 16, (), marks=pytest.mark.slow),
    pytest.param("gru", "actor", 16, (), marks=pytest.mark.slow),
    # Frame stacking: the window stored at each chunk start is the last 3 observations.
    ("lstm", "none", 16, ("frames=4",)),
    # Weight conditioning (vector critic, ω in the inputs) with the safety filter in training.
    ("lstm", "critic", 16, ("weights=conditioned", "critic=local", "shield=train")),
    # An expert per objective: each expert's slice of the stored hidden state.
    pytest.param("gru", "both", 16, ("weights=conditioned", "conditioning=experts"),
                 marks=pytest.mark.slow)])
def test_ppo_ratio_is_one_on_first_minibatch_across_episode_boundaries(cell, rnn, chunk, extra):
    # Episodes of 15 steps inside 64-step rollouts: several resets per sequence, and the
    # second update starts mid-episode from carried hidden states. With chunks of 16 steps
    # every chunk restarts from the hidden state stored mid-rollout (misaligned: ratio != 1).
    config = smoke(f"cell={cell}", f"rnn={rnn}", "env.max_steps=15", "total_timesteps=512",
                   f"chunk_length={chunk}", *extra)
    trainer = Trainer(config)
    state, metrics = updates(trainer, fresh_state(trainer), 2)
    assert float(metrics["episodes"].min()) >= 4  # boundaries really are inside the rollouts
    np.testing.assert_array_less(np.asarray(metrics["first_ratio_deviation"]), 1e-5)
    # ...and training then moves the policy (so the check above is not vacuous).
    assert float(metrics["approx_kl"].max()) > 0


@pytest.mark.parametrize("cell", ["lstm", "gru"])
def test_hidden_state_after_reset_equals_initial(cell):
    core = RecurrentCore(cell, 8)
    T, B, D, k = 12, 3, 5, 7
    xs = jax.random.normal(jax.random.key(0), (T, B, D))
    h0 = tuple(jax.random.normal(jax.random.key(i + 1), (B, 8)) for i in range(
        len(initial_hidden(cell, B, 8))))
    params = core.init(jax.random.key(9), h0, xs, jnp.zeros((T, B), bool))
    resets = jnp.zeros((T, B), bool).at[k, 1].set(True)
    out, _ = core.apply(params, h0, xs, resets)
    fresh, _ = core.apply(params, initial_hidden(cell, B, 8), xs[k:], jnp.zeros((T - k, B), bool))
    np.testing.assert_allclose(np.asarray(out[k:, 1]), np.asarray(fresh[:, 1]), atol=1e-6)
    # Sequences without a reset keep their memory of h0.
    assert not np.allclose(np.asarray(out[k:, 0]), np.asarray(fresh[:, 0]), atol=1e-4)


def test_frame_stacking_reads_the_last_k_inputs_and_nothing_before_a_reset():
    T, B, D, k = 9, 2, 3, 4
    xs = np.arange(T * B * D, dtype=np.float32).reshape(T, B, D) + 1.0
    past = np.full((B, (k - 1) * D), -1.0, np.float32)  # the carried window of earlier steps
    resets = np.zeros((T, B), bool)
    resets[5, 1] = True
    windows, (carry,) = stack_frames((jnp.asarray(past),), jnp.asarray(xs), jnp.asarray(resets))
    for b in range(B):
        history = [past[b, i * D:(i + 1) * D] for i in range(k - 1)]
        for t in range(T):
            if resets[t, b]:
                history = [np.zeros(D, np.float32)] * (k - 1)
            expected = np.concatenate(history[-(k - 1):] + [xs[t, b]])
            np.testing.assert_array_equal(np.asarray(windows[t, b]), expected)
            history.append(xs[t, b])
        np.testing.assert_array_equal(np.asarray(carry[b]), np.concatenate(history[-(k - 1):]))
    assert initial_hidden("stack", B, (k - 1) * D)[0].shape == (B, (k - 1) * D)


def test_frame_stacking_needs_networks_without_a_recurrent_layer():
    with pytest.raises(ConfigError, match='frames: frame stacking .* needs rnn = "none"'):
        smoke("frames=3")
    with pytest.raises(ConfigError, match="frames: must be >= 1"):
        smoke("frames=0", "rnn=none")


def test_feed_forward_networks_without_a_middle_layer():
    """rnn = "none" with rnn_size = 0: FC -> FC -> head (two hidden layers, as CrazyRL's and
    JaxMARL's feed-forward MAPPO), and it trains; a recurrent layer of width 0 is refused."""
    config = smoke("rnn=none", "rnn_size=0", "fc_size=24")
    trainer = Trainer(config)
    state, metrics = updates(trainer, fresh_state(trainer), config.num_updates)
    kernels = [leaf.shape for path, leaf in jax.tree_util.tree_leaves_with_path(
        state.params) if "kernel" in jax.tree_util.keystr(path)]
    obs, critic = trainer.raw_env.obs_size, trainer.critic_size
    assert sorted(kernels) == sorted([(obs, 24), (24, 24), (24, 3),
                                      (critic, 24), (24, 24), (24, 1)])
    assert np.all(np.isfinite(np.asarray(metrics["return"])))
    with pytest.raises(ConfigError, match='rnn_size: must be >= 1 with a recurrent layer'):
        smoke("rnn_size=0")


def test_dense_on_flattened_sequences_is_nn_dense():
    """The networks' layers flatten (T, B, D) to (T B, D) for speed: the parameters (names and
    shapes, so existing checkpoints and policy files load), outputs and gradients are those of
    nn.Dense on the (T, B, D) input."""
    import flax.linen as nn

    from jaxuav.networks.actor_critic import dense

    init = nn.initializers.lecun_normal()

    class Flat(nn.Module):
        @nn.compact
        def __call__(self, x):
            x = jnp.tanh(dense(5, init, x))
            return dense(3, init, x)

    class Plain(nn.Module):
        @nn.compact
        def __call__(self, x):
            x = jnp.tanh(nn.Dense(5, kernel_init=init)(x))
            return nn.Dense(3, kernel_init=init)(x)

    x = jax.random.normal(jax.random.key(0), (7, 4, 6))
    params = Plain().init(jax.random.key(1), x)
    flat = Flat().init(jax.random.key(1), x)
    assert jax.tree.structure(flat) == jax.tree.structure(params)
    assert jax.tree.map(jnp.shape, flat) == jax.tree.map(jnp.shape, params)
    np.testing.assert_allclose(Flat().apply(params, x), Plain().apply(params, x), rtol=1e-6,
                               atol=1e-6)
    loss = lambda m: lambda p: jnp.sum(jnp.sin(m.apply(p, x)))  # noqa: E731
    for g, w in zip(jax.tree.leaves(jax.grad(loss(Flat()))(params)),
                    jax.tree.leaves(jax.grad(loss(Plain()))(params))):
        np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("cell", ["lstm", "gru"])
def test_recurrent_backward_pass_equals_autodiff(cell):
    """The hand-written backward pass of the sequence loop gives autodiff's gradients, for
    every input, across episode resets and from a non-zero hidden state."""
    from jaxuav.networks.recurrent import GATES, _scan_forward, scan_cells

    T, B, H = 9, 4, 6
    keys = jax.random.split(jax.random.key(3), 5)
    w_h = jax.random.normal(keys[0], (H, GATES[cell] * H)) * 0.5
    x_proj = jax.random.normal(keys[1], (T, B, GATES[cell] * H))
    resets = jnp.zeros((T, B), bool).at[4, 1].set(True).at[0, 2].set(True)
    hidden = tuple(jax.random.normal(k, (B, H)) for k in keys[2:2 + len(
        initial_hidden(cell, B, H))])
    weights = jax.random.normal(keys[4], (T, B, H))

    def loss(run, w_h, x_proj, hidden):
        outputs, final = run(w_h, x_proj, hidden)
        return jnp.sum(weights * outputs) + sum(jnp.sum(f ** 2) for f in final)

    custom = lambda w, x, h: scan_cells(cell, w, x, resets, h)  # noqa: E731
    reference = lambda w, x, h: _scan_forward(cell, w, x, resets, h)[0]  # noqa: E731
    args = (w_h, x_proj, hidden)
    got = jax.grad(functools.partial(loss, custom), argnums=(0, 1, 2))(*args)
    want = jax.grad(functools.partial(loss, reference), argnums=(0, 1, 2))(*args)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-5, atol=1e-5)
    # The reset really cuts the gradient: nothing reaches sequence 2's initial state.
    np.testing.assert_array_equal(np.asarray(got[2][0][2]), 0.0)
    assert np.abs(np.asarray(got[2][0][0])).max() > 1e-3


def _value_change(config, perturb_uav):
    """|change| of every UAV's critic value when UAV `perturb_uav`'s observation changes."""
    trainer = Trainer(config)
    state = fresh_state(trainer)
    agent, carry = trainer.agent, state.env
    env_state = jax.tree.map(lambda x: x[0], carry.env_state)
    obs = carry.obs[0]
    gs = trainer.env.global_state(env_state, trainer.env_params)
    obs2 = obs.at[perturb_uav].add(0.5)
    # Rebuild the global state from the perturbed observation (same layout as the env's).
    o_size = trainer.raw_env.obs_size
    gs2 = gs.reshape(gs.shape[0], -1)
    joint = gs2[:, : trainer.raw_env.num_uavs * (o_size + 2)].reshape(gs.shape[0], -1, o_size + 2)
    joint = joint.at[:, perturb_uav, :o_size].set(obs2[perturb_uav])
    gs2 = jnp.concatenate([joint.reshape(gs.shape[0], -1),
                           gs2[:, trainer.raw_env.num_uavs * (o_size + 2):]], -1)

    def values(o, g):
        x = agent.critic_input(o[None, None], g[None, None])
        h = tuple(h[: x.shape[2]] for h in agent.init_hidden(1)[1])
        v, _ = agent.value(state.params, h, x, jnp.ones((1, 1), bool))
        return np.asarray(v[0, 0])

    return np.abs(values(obs2, gs2) - values(obs, gs))


def test_centralised_critic_sees_every_uav_and_local_critic_only_its_own():
    central = _value_change(smoke("critic=centralised", "env.num_uavs=3"), perturb_uav=2)
    assert central.shape == (1,) and central[0] > 0  # one value per env, moved by UAV 2
    local = _value_change(smoke("critic=local", "env.num_uavs=3"), perturb_uav=2)
    assert local.shape == (3,)
    assert local[2] > 0 and local[0] == 0 and local[1] == 0


def test_train_compiles_once_for_many_updates():
    config = smoke("total_timesteps=1024")
    trainer = Trainer(config)
    traces = {"n": 0}
    update = trainer.update

    def counted(state):
        traces["n"] += 1
        return update(state)

    trainer.update = counted
    run = jax.jit(trainer.run, static_argnums=1)
    state = fresh_state(trainer)
    state, _ = run(state, 3)
    state, _ = run(state, 3)
    assert traces["n"] == 1
    assert int(state.update) == 6


def test_same_seed_same_parameters_different_seed_differs():
    config = smoke("total_timesteps=512")
    train = jax.jit(make_train(config))
    a, b, c = (train(jax.random.key(s))[0].params for s in (0, 0, 1))
    same = jax.tree.leaves(jax.tree.map(lambda x, y: bool(jnp.array_equal(x, y)), a, b))
    diff = jax.tree.leaves(jax.tree.map(lambda x, y: bool(jnp.array_equal(x, y)), a, c))
    assert all(same)
    assert not all(diff)


@pytest.mark.slow
def test_vmapped_seeds_run_in_one_program():
    config = smoke("total_timesteps=512")
    keys = jnp.stack([jax.random.key(0), jax.random.key(1)])
    state, metrics = jax.jit(jax.vmap(make_train(config)))(keys)
    assert metrics["return"].shape == (2, config.num_updates)
    single, _ = jax.jit(make_train(config))(jax.random.key(1))
    np.testing.assert_allclose(
        np.asarray(jax.tree.leaves(state.params)[0][1]),
        np.asarray(jax.tree.leaves(single.params)[0]), rtol=1e-4, atol=1e-5)


def test_make_train_accepts_a_uav_env_of_other_shapes():
    config = smoke("env.num_uavs=3", "total_timesteps=256")
    env = UAVEnv(num_uavs=3, num_obstacles=0, grid_size=10, num_neighbours=1,
                 num_obstacles_observed=1, patch_half=1)
    with pytest.raises(ConfigError, match="env.max_steps: set in the config, but an env of"):
        make_train(config, env=env)  # the config's env params would be silently unused
    params = env.default_params.replace(max_steps=40)
    state, metrics = jax.jit(make_train(load(None, ["total_timesteps=256", "num_envs=4",
                                                    "num_steps=64", "chunk_length=16"]),
                                        env, params))(jax.random.key(0))
    kernel = state.params["actor"]["params"]["Torso_0"]["Dense_0"]["kernel"]
    assert kernel.shape[0] == env.obs_size != Trainer(config).raw_env.obs_size
    assert np.isfinite(np.asarray(metrics["value_loss"])).all()


@pytest.mark.slow
def test_trains_and_evaluates_another_env_of_the_contract():
    """A 2D rendezvous env sharing no code with UAVEnv, with 2 actions and 2 reward components:
    it trains (and learns to meet), and the policy object evaluates it."""
    config = load(None, ["env.id=Rendezvous-v0", "env.max_steps=60", "total_timesteps=24000",
                         "num_envs=8", "num_steps=60", "chunk_length=20", "fc_size=32",
                         "rnn_size=16", "lr=3e-3"])
    env, params = make_env(config), config.env_params()
    assert isinstance(env, RendezvousEnv) and isinstance(env, MultiAgentEnv)
    state, metrics = jax.jit(make_train(config))(jax.random.key(0))
    assert state.params["actor"]["params"]["log_std"].shape == (env.action_size,) == (2,)
    assert {"r_time", "r_progress", "final_distance", "success_rate"} <= set(metrics)
    assert "r_coverage" not in metrics
    distance = np.asarray(metrics["final_distance"])
    assert distance[-5:].mean() < 0.6 * distance[:5].mean(), distance
    policy = Policy(config, make_algorithm(config).actor_spec(), state.params["actor"])
    stats = policy.rollout(env, params, jax.random.key(1), episodes=32)
    assert stats["components"].shape == (32, 2) and stats["final_distance"].shape == (32,)
    assert np.all((stats["length"] >= 1) & (stats["length"] <= 60))
    obs, _ = env.reset(jax.random.key(2), params)
    assert env.observation_spec(params).contains(obs)
