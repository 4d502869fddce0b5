"""GAE against a plain NumPy loop, with terminations, truncations and bootstrapping."""

import jax.numpy as jnp
import numpy as np

from jaxuav.mappo.gae import compute_gae
from jaxuav.mappo.update import make_batch
from jaxuav.config import load


def numpy_gae(rewards, values, last_value, final_values, terminated, truncated, gamma, lam):
    """Reference: walk back over time; one env, a truncated step bootstraps from V(final)."""
    T = len(rewards)
    adv = np.zeros(T)
    next_adv = 0.0
    for t in reversed(range(T)):
        if terminated[t]:
            next_v = 0.0
        elif truncated[t]:
            next_v = final_values[t]
        else:
            next_v = values[t + 1] if t + 1 < T else last_value
        delta = rewards[t] + gamma * next_v - values[t]
        if terminated[t] or truncated[t]:
            next_adv = 0.0
        adv[t] = delta + gamma * lam * next_adv
        next_adv = adv[t]
    return adv, adv + values


def test_gae_matches_numpy_loop_with_terminations_and_truncations():
    rng = np.random.default_rng(0)
    T, E = 37, 5
    rewards = rng.normal(size=(T, E))
    values = rng.normal(size=(T, E))
    final_values = rng.normal(size=(T, E))
    last_value = rng.normal(size=E)
    terminated = rng.random((T, E)) < 0.1
    truncated = (rng.random((T, E)) < 0.1) & ~terminated
    gamma, lam = 0.97, 0.9
    next_values = np.concatenate([values[1:], last_value[None]], 0)
    next_values = np.where(truncated, final_values, next_values)
    adv, ret = compute_gae(jnp.asarray(rewards), jnp.asarray(values), jnp.asarray(next_values),
                           jnp.asarray(terminated), jnp.asarray(terminated | truncated),
                           gamma, lam)
    for e in range(E):
        ref_adv, ref_ret = numpy_gae(rewards[:, e], values[:, e], last_value[e],
                                     final_values[:, e], terminated[:, e], truncated[:, e],
                                     gamma, lam)
        np.testing.assert_allclose(np.asarray(adv[:, e]), ref_adv, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(np.asarray(ret[:, e]), ref_ret, rtol=1e-4, atol=1e-5)


def test_truncation_bootstraps_and_termination_does_not():
    # One step, value 0: the advantage is r + gamma * V(next) exactly.
    r, v = jnp.ones((1, 1)), jnp.zeros((1, 1))
    nv = jnp.full((1, 1), 10.0)
    adv_trunc, _ = compute_gae(r, v, nv, jnp.zeros((1, 1), bool), jnp.ones((1, 1), bool), 0.5, 1.0)
    adv_term, _ = compute_gae(r, v, nv, jnp.ones((1, 1), bool), jnp.ones((1, 1), bool), 0.5, 1.0)
    assert float(adv_trunc[0, 0]) == 6.0
    assert float(adv_term[0, 0]) == 1.0


class _Tr:
    """The fields of a Transition that make_batch reads."""

    def __init__(self, **kw):
        self.__dict__.update(kw)


def test_make_batch_uses_final_value_only_where_truncated():
    T, E, N = 4, 1, 2
    config = load(None, ["normalize_advantages=false", "gamma=1.0", "gae_lambda=1.0"])
    tr = _Tr(value=jnp.zeros((T, E, 1)), reward=jnp.zeros((T, E)),
             truncated=jnp.array([False, True, False, False])[:, None],
             terminated=jnp.zeros((T, E), bool),
             episode_end=jnp.array([False, True, False, False])[:, None],
             final_value=jnp.full((T, E, 1), 7.0), active=jnp.ones((T, E, N), bool))
    batch = make_batch(tr, jnp.full((E, 1), 3.0), config)
    # Steps 0-1 belong to the truncated episode (bootstrap 7), steps 2-3 to the next (last 3).
    np.testing.assert_allclose(np.asarray(batch.advantages[:, 0, 0]), [7, 7, 3, 3])
    assert batch.advantages.shape == (T, E, N)


def test_to_sequences_cuts_each_env_rollout_into_consecutive_chunks():
    from jaxuav.mappo.update import to_sequences

    T, E, L = 6, 2, 3
    steps = jnp.arange(T)[:, None, None] * 10 + jnp.arange(E)[None, :, None]  # 10 t + e
    batch = to_sequences((steps, jnp.zeros((T, E))), L)
    seq = batch[0][..., 0]  # (L, S) with S = E T / L = 4
    assert seq.shape == (L, 4) and batch[1].shape == (L, 4)
    # Sequence c E + e holds steps c L .. c L + L - 1 of env e, in order.
    np.testing.assert_array_equal(seq[:, 0], [0, 10, 20])  # chunk 0, env 0
    np.testing.assert_array_equal(seq[:, 1], [1, 11, 21])  # chunk 0, env 1
    np.testing.assert_array_equal(seq[:, 2], [30, 40, 50])  # chunk 1, env 0
    np.testing.assert_array_equal(seq[:, 3], [31, 41, 51])


def numpy_episode_weights(starts, active, min_steps):
    """Reference: walk each env's steps, cutting at every start; weigh a piece's steps by
    1 / max(its length, min_steps), then scale to a mean of 1 over flying agents' steps."""
    T, E = starts.shape
    w = np.zeros((T, E))
    for e in range(E):
        cuts = [0] + [t for t in range(1, T) if starts[t, e]] + [T]
        for a, b in zip(cuts[:-1], cuts[1:]):
            w[a:b, e] = 1.0 / max(b - a, min_steps)
    count = active.sum(-1)
    return w * count.sum() / (w * count).sum()


def test_episode_weighting_gives_every_episode_the_same_share_of_the_policy_loss():
    from jaxuav.mappo.update import episode_weights

    rng = np.random.default_rng(1)
    T, E, N = 40, 3, 2
    starts = rng.random((T, E)) < 0.15
    starts[0, 0] = True  # env 0 starts an episode at the rollout's first step; others continue
    active = rng.random((T, E, N)) < 0.8
    w = np.asarray(episode_weights(jnp.asarray(starts), jnp.asarray(active), 4))
    np.testing.assert_allclose(w, numpy_episode_weights(starts, active, 4), rtol=1e-5)
    # Pieces of at least min_steps steps have the same total weight whatever their length.
    long = starts.copy()
    long[:, :] = False
    long[[0, 5, 25], 0] = True  # env 0: pieces of 5, 20 and 15 steps
    w = np.asarray(episode_weights(jnp.asarray(long), jnp.ones((T, E, N), bool), 4))
    np.testing.assert_allclose([w[0:5, 0].sum(), w[5:25, 0].sum(), w[25:, 0].sum()],
                               w[:, 1].sum(), rtol=1e-5)  # env 1: one piece of 40 steps
    assert abs(w.mean() - 1.0) < 1e-5

    # make_batch multiplies the normalised advantages by them (step weighting: unchanged).
    config = load(None, ["gamma=0.9", "gae_lambda=0.9"])
    tr = _Tr(value=jnp.asarray(rng.normal(size=(T, E, 1)), jnp.float32),
             reward=jnp.asarray(rng.normal(size=(T, E)), jnp.float32),
             truncated=jnp.zeros((T, E), bool), terminated=jnp.asarray(np.roll(starts, -1, 0)),
             episode_end=jnp.asarray(np.roll(starts, -1, 0)),
             final_value=jnp.zeros((T, E, 1)), active=jnp.asarray(active),
             starts=jnp.asarray(starts))
    step = make_batch(tr, jnp.zeros((E, 1)), config)
    episode = make_batch(tr, jnp.zeros((E, 1)), config.replace(loss_weighting="episode",
                                                               episode_min_steps=4))
    expected = np.asarray(step.advantages) * numpy_episode_weights(starts, active, 4)[..., None]
    np.testing.assert_allclose(np.asarray(episode.advantages), expected, rtol=1e-4, atol=1e-5)
