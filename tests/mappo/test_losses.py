"""The clipped losses against values computed by hand on a tiny batch, and the categorical
head's probabilities against NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuav.mappo.losses import actor_loss, critic_loss


def test_actor_loss_hand_computed():
    # ratios e^0.5 = 1.6487 (clipped to 1.2 for A > 0), e^-0.5 = 0.6065 (clipped to 0.8 for
    # A < 0: min picks the clipped, more pessimistic value), and 1.
    log_prob = jnp.array([0.5, -0.5, 0.0, 0.3])
    old = jnp.zeros(4)
    adv = jnp.array([2.0, -1.0, 3.0, 5.0])
    ent = jnp.array([1.0, 2.0, 3.0, 100.0])
    mask = jnp.array([True, True, True, False])  # last sample is a landed UAV: ignored
    loss, stats = actor_loss(log_prob, old, adv, ent, mask, clip_eps=0.2, ent_coef=0.1)
    surrogate = np.array([1.2 * 2.0, 0.8 * -1.0, 1.0 * 3.0]).mean()
    entropy = 2.0
    assert float(loss) == pytest.approx(-(surrogate + 0.1 * entropy), rel=1e-6)
    assert float(stats["clip_fraction"]) == pytest.approx(2 / 3)
    assert float(stats["entropy"]) == pytest.approx(2.0)


def test_actor_loss_unclipped_when_ratio_moves_against_advantage():
    # ratio 1.6487 with a negative advantage: min takes the unclipped (more negative) term.
    loss, _ = actor_loss(jnp.array([0.5]), jnp.zeros(1), jnp.array([-1.0]), jnp.zeros(1),
                         jnp.ones(1, bool), 0.2, 0.0)
    assert float(loss) == pytest.approx(np.exp(0.5), rel=1e-6)


def test_critic_loss_hand_computed():
    values = jnp.array([1.0, 0.0, 2.0])
    old = jnp.array([0.0, 0.0, 1.9])
    targets = jnp.array([1.0, 1.0, 0.0])
    # sample 0: unclipped 0, clipped (0.2 - 1)^2 = 0.64 -> max 0.64
    # sample 1: both (0 - 1)^2 = 1
    # sample 2: unclipped 4, clipped (2.0 - 0)^2 = 4 (within eps) -> 4
    loss = critic_loss(values, old, targets, clip_eps=0.2)
    assert float(loss) == pytest.approx((0.64 + 1.0 + 4.0) / 3, rel=1e-6)


def test_categorical_head_against_numpy():
    """The actor of an env with discrete actions (head "categorical"): one-hot float32
    samples drawn as softmax(logits) says, log-probabilities and entropy as NumPy computes them
    from the logits, the mode the argmax's one-hot, no log_std parameter, and the agent's
    reshape keeps the logits."""
    from jaxuav.mappo.agent import _reshape_dist
    from jaxuav.networks import Actor, initial_hidden

    actor = Actor(action_size=5, fc_size=8, rnn_size=8, cell=None, head="categorical")
    obs = jax.random.normal(jax.random.key(0), (1, 6, 4))  # (T, B, O)
    hidden, resets = initial_hidden(None, 6, 0), jnp.zeros((1, 6), bool)
    params = actor.init(jax.random.key(1), hidden, obs, resets)
    assert "log_std" not in params["params"]
    # Scale the head so that the distribution is far from uniform, then compare with NumPy.
    assert sorted(params["params"]) == ["Dense_0", "Torso_0"]  # the head, the torso
    head = jax.tree.map(lambda x: x * 300.0, params["params"]["Dense_0"])
    params = {"params": {**params["params"], "Dense_0": head}}
    dist, _ = actor.apply(params, hidden, obs, resets)
    logits = np.asarray(dist.logits, np.float64)[0]  # (6, 5)
    log_p = logits - logits.max(-1, keepdims=True)
    log_p -= np.log(np.exp(log_p).sum(-1, keepdims=True))
    p = np.exp(log_p)
    assert p.max() > 0.5  # not the near-uniform start
    eye = np.eye(5, dtype=np.float32)
    for k in range(5):
        np.testing.assert_allclose(dist.log_prob(jnp.broadcast_to(eye[k], (1, 6, 5)))[0],
                                   log_p[:, k], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(dist.entropy()[0], -(p * log_p).sum(-1), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(dist.mode()[0], eye[logits.argmax(-1)])
    samples, log_prob = dist.sample_and_log_prob(seed=jax.random.key(2), sample_shape=20_000)
    samples = np.asarray(samples)[:, 0]  # (20000, 6, 5)
    assert samples.dtype == np.float32 and np.all(samples.sum(-1) == 1.0)
    assert set(np.unique(samples)) == {0.0, 1.0}
    np.testing.assert_allclose(samples.mean(0), p, atol=0.015)
    np.testing.assert_allclose(np.asarray(log_prob)[:, 0], (samples * log_p).sum(-1),
                               rtol=1e-5, atol=1e-6)
    # The agent reshapes (T, E N, A) distributions to (T, E, N, A): the logits come along.
    reshaped = _reshape_dist(dist, (1, 2, 3))
    np.testing.assert_array_equal(reshaped.logits, np.asarray(dist.logits).reshape(1, 2, 3, 5))
    assert reshaped.mode().dtype == jnp.float32
