"""One PPO update: GAE, then epochs x minibatches of whole recurrent training sequences.

A training sequence is one env's rollout, or with `chunk_length` a fixed-length piece of it
that starts from the hidden state the rollout stored there. Sequences are shuffled between
minibatches, never split or reordered in time. Shorter chunks mean fewer sequential recurrent
steps per minibatch (the update's cost on CPU) and more, less correlated sequences to shuffle;
the stored hidden states come from the parameters that collected the rollout.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from jaxuav.config import PPOConfig
from jaxuav.mappo.agent import Agent
from jaxuav.mappo.gae import compute_gae
from jaxuav.mappo.losses import actor_loss, critic_loss
from jaxuav.mappo.rollout import Transition


class Batch(NamedTuple):
    """A rollout ready for training; leading axes (T, E), or (L, S) once cut into sequences."""

    tr: Transition
    advantages: jax.Array  # (T, E, N), per UAV (broadcast from the critic's K)
    targets: jax.Array  # (T, E, K) value targets, (T, E, K, R) for the vector critic


def to_sequences(batch: Batch, length: int) -> Batch:
    """(T, E, ...) -> (L, S, ...) with L = length and S = E T / L sequences; sequence
    c E + e is steps [c L, (c + 1) L) of env e."""
    def cut(x):
        t, e = x.shape[:2]
        x = x.reshape(t // length, length, e, *x.shape[2:])
        return jnp.swapaxes(x, 0, 1).reshape(length, (t // length) * e, *x.shape[3:])
    return jax.tree.map(cut, batch)


def make_batch(tr: Transition, last_value: jax.Array, config: PPOConfig,
               weights: jax.Array | None = None, scale_objectives: bool = False,
               groups: jax.Array | None = None, num_groups: int = 1) -> Batch:
    """GAE over the rollout; truncated steps bootstrap from V(final observation).

    weights None: the scalar critic, GAE of the team reward. Otherwise the vector critic
    (values (T, E, K, R)): GAE per reward component of tr.info["reward_components"] with the
    same discount, lambda and episode flags, and the actor's advantage is ω·A (paper eq. 13)
    with weights ω of shape (R,) or per step (T, E, R). Normalisation comes after the
    weighting: normalising each component first would give every objective the same scale and
    undo ω. GAE is linear in rewards and values, so with a fixed ω and a scalar value equal to
    ω·V the two critics give the same advantages. scale_objectives (objective_scale="batch"):
    each component's advantage is divided by its standard deviation over the batch (active
    agents) before the weighting, so ω weighs objectives of any scale by relative importance
    (the advantages are then unchanged by scaling one component's rewards).

    groups (T, E) ints in [0, num_groups), None: one group. The objective scale and the
    advantage normalisation are computed over each group's steps apart, and with more than
    one group each group weighs alike in the policy loss (the advantages of a group with a
    share s of the active agents' steps are multiplied by 1 / (s G) for the G groups that
    have steps), as if each group had a batch of its own.
    """
    next_values = jnp.concatenate([tr.value[1:], last_value[None]], axis=0)
    next_values = jnp.where(_expand(tr.truncated, next_values.ndim), tr.final_value,
                            next_values)
    if weights is None:
        rewards = _expand(tr.reward, tr.value.ndim)
    else:
        rewards = tr.info["reward_components"][:, :, None, :]  # (T, E, 1, R)
    rewards = jnp.broadcast_to(rewards, tr.value.shape)
    term = jnp.broadcast_to(_expand(tr.terminated, tr.value.ndim), tr.value.shape)
    end = jnp.broadcast_to(_expand(tr.episode_end, tr.value.ndim), tr.value.shape)
    adv, targets = compute_gae(rewards, tr.value, next_values, term, end, config.gamma,
                               config.gae_lambda)
    n = tr.active.shape[-1]
    groups = jnp.zeros(tr.reward.shape, jnp.int32) if groups is None else groups
    member = jax.nn.one_hot(groups, num_groups, dtype=adv.dtype)  # (T, E, G)
    active = tr.active.astype(adv.dtype)
    if weights is not None:
        if scale_objectives:
            # K = N: a value per agent, counted where the agent flies; K = 1: every step.
            mask = active if adv.shape[2] == n else jnp.ones(adv.shape[:3], adv.dtype)
            adv = adv / (_group_moments(adv, mask, member)[1] + 1e-8)
        omega = jnp.broadcast_to(weights, tr.reward.shape + weights.shape[-1:])  # (T, E, R)
        adv = jnp.einsum("tekr,ter->tek", adv, omega)
    k = adv.shape[-1]
    adv = jnp.broadcast_to(adv, adv.shape[:-1] + (n,)) if k == 1 else adv
    if config.normalize_advantages:
        mean, std = _group_moments(adv[..., None], active, member)
        adv = (adv - mean[..., 0]) / (std[..., 0] + 1e-8)
    if num_groups > 1:
        count = jnp.einsum("ten,teg->g", active, member)
        share = count / jnp.maximum(count.sum(), 1.0)
        weight = jnp.where(count > 0, 1.0 / (jnp.maximum(share, 1e-12)
                                             * jnp.maximum((count > 0).sum(), 1)), 0.0)
        adv = adv * (member @ weight)[..., None]
    if config.loss_weighting == "episode":
        adv = adv * episode_weights(tr.starts, tr.active, config.episode_min_steps)[..., None]
    return Batch(tr=tr, advantages=adv, targets=targets)


def episode_weights(starts: jax.Array, active: jax.Array, min_steps: int) -> jax.Array:
    """(T, E) weight of each step so that every episode weighs alike in the policy loss:
    1 / max(steps of its episode in this rollout, min_steps), scaled to a mean of 1 over the
    active agents' steps (active (T, E, N)). An episode is a run of steps of one env from a
    `starts` (T, E) to the next; the rollout's first steps continue one from the last update.
    Multiplying an advantage by a positive weight weighs its step's clipped PPO term by it."""
    t, e = starts.shape
    piece = jnp.cumsum(starts, axis=0) + jnp.arange(e) * (t + 1)  # (T, E) ids, unique per env
    steps = jax.ops.segment_sum(jnp.ones(t * e), piece.reshape(-1), num_segments=e * (t + 1))
    weight = 1.0 / jnp.maximum(steps[piece], min_steps)
    count = active.sum(-1).astype(weight.dtype)  # (T, E) agents flying at each step
    return weight * jnp.maximum(count.sum(), 1.0) / jnp.maximum(jnp.sum(weight * count), 1e-12)


def _group_moments(x: jax.Array, mask: jax.Array, member: jax.Array
                   ) -> tuple[jax.Array, jax.Array]:
    """Mean and standard deviation of each component of x (T, E, K, R) over the entries
    where mask (T, E, K) is 1, per group (member (T, E, G), one-hot); returned per step,
    (T, E, 1, R) each: the statistics of the step's own group ((R,) with one group)."""
    if member.shape[-1] == 1:  # one group: plain sums (the same numbers as before groups)
        mask = mask[..., None]
        count = jnp.maximum(mask.sum(), 1.0)
        mean = jnp.sum(x * mask, axis=(0, 1, 2)) / count
        std = jnp.sqrt(jnp.sum(((x - mean) * mask) ** 2, axis=(0, 1, 2)) / count)
        return mean, std
    weight = mask[..., None] * member[:, :, None, :]  # (T, E, K, G)
    count = jnp.maximum(weight.sum((0, 1, 2)), 1.0)[:, None]  # (G, 1)
    mean = jnp.einsum("tekg,tekr->gr", weight, x) / count
    per_step = lambda stat: jnp.einsum("teg,gr->ter", member, stat)[:, :, None, :]
    var = jnp.einsum("tekg,tekr->gr", weight, (x - per_step(mean)) ** 2) / count
    return per_step(mean), per_step(jnp.sqrt(var))


def _expand(x: jax.Array, ndim: int) -> jax.Array:
    """x with trailing axes of size 1 up to ndim dimensions."""
    return x.reshape(x.shape + (1,) * (ndim - x.ndim))


def loss_fn(params: dict, agent: Agent, batch: Batch, config: PPOConfig):
    """Total loss of one minibatch of M sequences (leading axes (L, M)), each re-run through
    the recurrent layers from the hidden state stored at its first step."""
    tr = batch.tr
    hidden0 = tuple(tuple(h[0].reshape(-1, h.shape[-1]) for h in hidden)
                    for hidden in (tr.hidden_actor, tr.hidden_critic))
    dist, _ = agent.policy(params, hidden0[0], tr.obs, tr.starts)
    log_prob = dist.log_prob(tr.action)
    a_loss, stats = actor_loss(log_prob, tr.log_prob, batch.advantages, dist.entropy(),
                               tr.active, config.clip_eps, config.ent_coef)
    values, _ = agent.value(params, hidden0[1], tr.critic_obs, tr.starts)
    v_loss = critic_loss(values, tr.value, batch.targets, config.value_clip_eps)
    if agent.vector_critic:  # each component's loss counts as much as the scalar critic's
        v_loss = v_loss * values.shape[-1]
    stats = dict(stats, actor_loss=a_loss, value_loss=v_loss)
    return a_loss + config.vf_coef * v_loss, stats


def ppo_update(agent: Agent, optimizer: optax.GradientTransformation, params: dict,
               opt_state, batch: Batch, key: jax.Array, config: PPOConfig,
               sequence_length: int):
    """Epochs x minibatches over the batch (T, E) cut into sequences of `sequence_length`
    steps; each minibatch is a random subset of whole sequences.
    Returns params, opt_state and per-minibatch statistics of shape (epochs, minibatches)."""
    batch = to_sequences(batch, sequence_length)
    num_seq = batch.tr.reward.shape[1]
    per_mb = num_seq // config.num_minibatches
    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

    def minibatch(state, seq_idx):
        params, opt_state = state
        mb = jax.tree.map(lambda x: x[:, seq_idx], batch)
        (_, stats), grads = grad_fn(params, agent, mb, config)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        stats["grad_norm"] = optax.tree.norm(grads)
        return (params, opt_state), stats

    def epoch(state, key):
        perm = jax.random.permutation(key, num_seq).reshape(config.num_minibatches, per_mb)
        return jax.lax.scan(minibatch, state, perm)

    (params, opt_state), stats = jax.lax.scan(
        epoch, (params, opt_state), jax.random.split(key, config.update_epochs))
    return params, opt_state, stats
