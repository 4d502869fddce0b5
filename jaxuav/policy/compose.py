"""Weight-conditioned policies trained apart, flown as one: each region of ω flies with its
own member.

    hover = Policy.open("runs/safety-corner")      # trained at ω = (0, 1, 0)
    full = Policy.open("runs/whole-simplex")
    edge = Policy.open("runs/time-safety-edge")    # trained on ω with coverage <= 0.1
    one = compose_by_regions([hover, full, edge], [("safety", 0.95), ("coverage", 0.175)])
    one.save("one.msgpack")                        # one policy for every ω

Member k < K - 1 flies the ω whose `where[k]` component weighs at least its value, the first
region that holds; the last member flies the rest. The result is an ordinary policy of
`conditioning = "experts"` with the regions gate (`jaxuav.networks.actor_critic.Gate`): its
experts are the members' actors unchanged (an expert is the plain actor's network, its state
a slice of the mixture's), so away from a region's edge (a few `temperature` of it) it flies
exactly as the member of that region does, and every path that flies a policy (evaluate,
the front, export) flies it. Its config is the first member's with the network keys of the
regions; the members' own training configs stay in their own files.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import jax.numpy as jnp

from jaxuav.config import ConfigError
from jaxuav.policy.actor import Policy

# The member fields that must agree: the actors become one network's experts.
_SAME = ("obs_size", "action_size", "cell", "fc_size", "rnn_size", "activation", "num_weights",
         "frames", "head")


def compose_by_regions(members: Sequence[Policy], where: Sequence[tuple[str, float]],
                       temperature: float = 0.005) -> Policy:
    """One policy of K members and K - 1 regions ((component, least weight), ...): see the
    module docstring. At temperature 0.005 a member has 99.9% of the gate 0.035 inside its
    region's edge. Refuses members that cannot be one network's experts."""
    members, where = list(members), [(str(c), float(w)) for c, w in where]
    problems = []
    if len(members) < 2 or len(where) != len(members) - 1:
        problems.append(f"members, where: K >= 2 members need K - 1 regions, got "
                        f"{len(members)} and {len(where)}")
    for k, member in enumerate(members):
        if not member.conditioned:
            problems.append(f"member {k}: trained for fixed weights; only weights=conditioned "
                            f"policies read ω")
        elif member.spec.conditioning != "input":
            problems.append(f"member {k}: conditioning \"{member.spec.conditioning}\"; only "
                            f"networks that read ω as input become experts")
        differ = [f for f in _SAME if getattr(member.spec, f) != getattr(members[0].spec, f)]
        if differ:
            problems.append(f"member {k}: another network than member 0's ({', '.join(differ)} "
                            f"differ); the members must have the same architecture")
        if member.config.env != members[0].config.env:
            problems.append(f"member {k}: trained on another env than member 0 (their env "
                            f"sections differ)")
    names = list(members[0].env.reward_components) if members else []
    for component, least in where:
        if component not in names:
            problems.append(f"where: {component!r} is not a reward component of "
                            f"{members[0].config.env.id}; use one of {names}")
        if not 0.0 < least < 1.0:
            problems.append(f"where: {component}'s least weight must lie in (0, 1), got {least}")
    if not temperature > 0.0:
        problems.append(f"temperature: must be > 0, got {temperature}")
    if problems:
        raise ConfigError(problems)
    regions = tuple((names.index(c), w) for c, w in where)
    spec = dataclasses.replace(members[0].spec, conditioning="experts", expert_split=-1,
                               expert_regions=regions, expert_temperature=temperature)
    config = members[0].config.replace(
        conditioning="experts", expert_split="", expert_temperature=temperature,
        expert_regions=",".join(f"{c}={w}" for c, w in where))
    experts = jax.tree.map(lambda *leaves: jnp.stack(leaves),
                           *(m.params["params"] for m in members))
    return Policy(config, spec, {"params": {"Experts": experts}})
