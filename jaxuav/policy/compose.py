"""Two weight-conditioned policies trained apart, flown as one: each side of a split of ω
flies with its own.

    edge = Policy.open("runs/time-safety-edge")     # trained on ω with coverage <= 0.1
    full = Policy.open("runs/whole-simplex")
    both = split_by_weight(edge, full, "coverage", at=0.175)
    both.save("both.msgpack")                      # one policy for every ω

The result is an ordinary policy of `conditioning = "experts"` with the split gate
(`jaxuav.networks.actor_critic.Gate`): ω with the component's weight below `at` fly with
`low`, above it with `high`, their means blended only within a few `temperature` of `at`.
Its experts are the two actors unchanged (an expert is the plain actor's network, its state
a slice of the mixture's), so it flies exactly as the member of its side does, and every
path that flies a policy (evaluate, the front, export) flies it. Its config is `high`'s with
the network keys of the split; its two members' training configs stay in their own files.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxuav.config import ConfigError
from jaxuav.policy.actor import Policy

# The member fields that must agree: the two actors become one network's two experts.
_SAME = ("obs_size", "action_size", "cell", "fc_size", "rnn_size", "activation", "num_weights",
         "frames", "head")


def split_by_weight(low: Policy, high: Policy, component: str, at: float,
                    temperature: float = 0.005) -> Policy:
    """One policy flying `low` where ω's `component` weight is below `at` and `high` above;
    the gate's share of `high` is sigmoid((ω_component - at) / temperature) (at 0.005, 99.9%
    of either side 0.035 from `at`). Refuses members that cannot be one network's experts."""
    problems = []
    for side, member in (("low", low), ("high", high)):
        if not member.conditioned:
            problems.append(f"{side}: trained for fixed weights; only weights=conditioned "
                            f"policies read ω")
        elif member.spec.conditioning != "input":
            problems.append(f"{side}: conditioning \"{member.spec.conditioning}\"; only "
                            f"networks that read ω as input become experts")
    differ = [f for f in _SAME if getattr(low.spec, f) != getattr(high.spec, f)]
    if differ:
        problems.append(f"low and high: other networks ({', '.join(differ)} differ); the "
                        f"members must have the same architecture")
    if low.config.env != high.config.env:
        problems.append("low and high: trained on different envs (their env sections differ)")
    names = list(high.env.reward_components)
    if component not in names:
        problems.append(f"component: {component!r} is not a reward component of "
                        f"{high.config.env.id}; use one of {names}")
    if not 0.0 < at < 1.0:
        problems.append(f"at: the split's weight must lie in (0, 1), got {at}")
    if not temperature > 0.0:
        problems.append(f"temperature: must be > 0, got {temperature}")
    if problems:
        raise ConfigError(problems)
    spec = dataclasses.replace(high.spec, conditioning="experts",
                               expert_split=names.index(component), expert_split_at=at,
                               expert_temperature=temperature)
    config = high.config.replace(conditioning="experts", expert_split=component,
                                 expert_split_at=at, expert_temperature=temperature)
    experts = jax.tree.map(lambda a, b: jnp.stack([a, b]), low.params["params"],
                           high.params["params"])
    return Policy(config, spec, {"params": {"Experts": experts}})
