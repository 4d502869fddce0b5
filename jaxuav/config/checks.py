"""Range and consistency checks of a typed config; every problem names its key.

The env's own keys are the env's to check (`env_section`); here: the run, network, PPO,
reward-weight and shield sections, and how they fit the env (one weight bound per reward
component of the env; a shield only where the env has a safety filter).
"""

from __future__ import annotations

from jaxuav import registry
from jaxuav.config.schema import Config


def problems(c: Config, env_ok: bool = True) -> list[str]:
    """Every problem of `c`; env_ok=False (the env section has problems of its own) leaves out
    the checks that need the env."""
    p = []

    def need(ok: bool, msg: str):
        if not ok:
            p.append(msg)

    for key in ("num_envs", "num_steps", "num_seeds", "update_epochs", "num_minibatches",
                "fc_size", "updates_per_chunk", "checkpoint_every",
                "keep_checkpoints", "total_timesteps", "shield_iterations"):
        need(getattr(c, key) >= 1, f"{key}: must be >= 1, got {getattr(c, key)}")
    need(c.rnn_size >= (0 if c.rnn == "none" else 1),
         f"rnn_size: must be >= 1 with a recurrent layer (rnn = \"{c.rnn}\"), got {c.rnn_size}; "
         f"0 (no middle layer) is for rnn = \"none\"" if c.rnn != "none" else
         f"rnn_size: must be >= 0, got {c.rnn_size}")
    need(c.seed >= 0, f"seed: must be >= 0, got {c.seed}")
    need(c.devices == "auto" or c.devices >= 1,
         f"devices: must be >= 1 or \"auto\", got {c.devices}")
    need(c.lr > 0, f"lr: must be > 0, got {c.lr}")
    need(0 < c.gamma <= 1, f"gamma: the discount must be in (0, 1], got {c.gamma}")
    need(0 <= c.gae_lambda <= 1, f"gae_lambda: must be in [0, 1], got {c.gae_lambda}")
    need(c.clip_eps > 0, f"clip_eps: must be > 0, got {c.clip_eps}")
    need(c.value_clip_eps > 0, f"value_clip_eps: must be > 0, got {c.value_clip_eps}")
    need(c.ent_coef >= 0, f"ent_coef: must be >= 0, got {c.ent_coef}")
    need(c.vf_coef > 0, f"vf_coef: must be > 0, got {c.vf_coef}")
    need(c.max_grad_norm > 0, f"max_grad_norm: must be > 0, got {c.max_grad_norm}")
    need(c.weights_concentration > 0,
         f"weights_concentration: must be > 0, got {c.weights_concentration}")
    need(0 <= c.weights_corners <= 1,
         f"weights_corners: the share of episodes at a corner must be in [0, 1], got "
         f"{c.weights_corners}")
    need(not c.weights_corners or c.weights_distribution == "dirichlet",
         f"weights_corners: corners of the simplex are drawn with weights_distribution = "
         f"\"dirichlet\", got \"{c.weights_distribution}\"")
    need(c.objective_scale == "none" or c.vector_critic,
         f"objective_scale: \"{c.objective_scale}\" scales each reward component's "
         f"advantage, which needs the vector critic (weights = \"conditioned\" or "
         f"value_head = \"vector\")")
    need(c.advantage_groups == "batch" or c.weights == "conditioned",
         f"advantage_groups: \"{c.advantage_groups}\" groups episodes by their own ω, which "
         f"needs weights = \"conditioned\", got weights = \"{c.weights}\"")
    need(c.network.conditioning == "input" or c.weights == "conditioned",
         f"conditioning: \"{c.network.conditioning}\" is how a weight-conditioned network "
         f"reads ω; it needs weights = \"conditioned\", got weights = \"{c.weights}\"")
    need(c.network.expert_temperature > 0,
         f"expert_temperature: the experts' gate softmax(ω / expert_temperature) needs a "
         f"value > 0, got {c.network.expert_temperature}")
    try:
        regions = c.network.regions()
        need(all(0.0 < least < 1.0 for _, least in regions),
             f"expert_regions: each region's least weight must lie in (0, 1), got "
             f"{c.network.expert_regions!r}")
    except ValueError as err:
        regions = ()
        p.append(f"expert_regions: {err}; write component=weight,... (e.g. "
                 f"\"safety=0.95,coverage=0.175\")")
    need(not regions or (c.network.conditioning == "experts" and not c.network.expert_split),
         f"expert_regions: regions of the experts of conditioning = \"experts\", without "
         f"expert_split; got conditioning = \"{c.network.conditioning}\", expert_split = "
         f"\"{c.network.expert_split}\"")
    need(not c.network.expert_split or c.network.conditioning == "experts",
         f"expert_split: splits the experts of conditioning = \"experts\", got conditioning "
         f"= \"{c.network.conditioning}\"")
    need(c.ppo.episode_min_steps >= 1,
         f"episode_min_steps: the steps below which a piece of an episode weighs by its "
         f"steps (loss_weighting = \"episode\") must be >= 1, got {c.ppo.episode_min_steps}")
    need(c.chunk_length >= 0, f"chunk_length: must be >= 0 (0: the whole rollout), "
                              f"got {c.chunk_length}")
    need(c.network.frames >= 1, f"frames: must be >= 1 (1: no frame stacking), got "
                                f"{c.network.frames}")
    need(c.network.frames == 1 or c.rnn == "none",
         f"frames: frame stacking ({c.network.frames}) is the memory of networks without a "
         f"recurrent layer; it needs rnn = \"none\", got rnn = \"{c.rnn}\"")
    p += _sequences(c)
    if env_ok:
        p += _with_env(c)
    return p


def _sequences(c: Config) -> list[str]:
    p = []
    chunks_ok = c.num_steps >= 1 and c.chunk_length >= 0
    if chunks_ok and c.chunk_length and c.num_steps % c.chunk_length:
        chunks_ok = False
        p.append(f"chunk_length: {c.chunk_length} does not divide num_steps={c.num_steps}; use "
                 f"a divisor of {c.num_steps}, or 0 for the whole rollout")
    if chunks_ok and c.num_envs >= 1 and c.num_minibatches >= 1 \
            and c.num_sequences % c.num_minibatches:
        p.append(f"num_minibatches: {c.num_minibatches} does not divide the "
                 f"{c.num_sequences} training sequences per update (num_envs={c.num_envs} x "
                 f"{c.num_sequences // c.num_envs} chunks of {c.sequence_length} steps; "
                 f"minibatches are whole sequences); use a divisor of {c.num_sequences}")
    if c.num_envs >= 1 and c.num_steps >= 1 and c.total_timesteps < c.num_envs * c.num_steps:
        p.append(f"total_timesteps: {c.total_timesteps} is less than one update "
                 f"(num_envs x num_steps = {c.num_envs * c.num_steps})")
    return p


def _with_env(c: Config) -> list[str]:
    p = []
    env, params = registry.make_from(c.env)
    names = env.reward_components
    if c.weights == "conditioned" and not hasattr(params, "reward_weights"):
        p.append(f"weights: 'conditioned' needs params with reward_weights; {c.env.id}'s "
                 f"have none")
    if c.network.expert_split and c.network.expert_split not in names:
        p.append(f"expert_split: {c.network.expert_split!r} is not a reward component of "
                 f"{c.env.id}; allowed: {', '.join(names)}")
    try:
        unknown = [name for name, _ in c.network.regions() if name not in names]
    except ValueError:
        unknown = []  # reported above
    if unknown:
        p.append(f"expert_regions: {', '.join(map(repr, unknown))} not a reward component of "
                 f"{c.env.id}; allowed: {', '.join(names)}")
    if c.weights == "conditioned" and c.weights_distribution == "box":
        r, low, high = len(names), c.weights_low, c.weights_high
        if len(low) != r or len(high) != r:
            p.append(f"weights_low, weights_high: the box needs {r} lower and {r} upper bounds "
                     f"({', '.join(names)}), got {list(low)} and {list(high)}")
        elif not all(0 <= a <= b for a, b in zip(low, high)) or not any(b > 0 for b in high):
            p.append(f"weights_low, weights_high: need 0 <= low <= high and some high > 0, got "
                     f"{list(low)} and {list(high)}")
    shield = registry.shield_of(c.env.id)
    if c.shield == "train" and shield is None:
        p.append(f"shield: 'train' needs a safety filter, and none fits {c.env.id}; use "
                 f"shield=off (or eval, which flies such an env bare)")
    if c.shield != "off" and shield is not None:
        p += shield.problems(shield.settings(c.safety.settings()), params)
    return p
