"""The clipped losses against values computed by hand on a tiny batch."""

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
