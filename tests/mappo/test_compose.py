"""Conditioned policies trained apart, flown as one by regions of ω
(`jaxuav.policy.compose`, `jaxuav compose`)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import CONFIGS
from jaxuav.config import ConfigError, load
from jaxuav.mappo.trainer import Trainer
from jaxuav.policy import Policy, compose_by_regions


def policy(seed, *overrides):
    """A weight-conditioned smoke policy of fresh parameters drawn from `seed`."""
    config = load(CONFIGS / "smoke.toml", ["weights=conditioned", f"seed={seed}", *overrides])
    trainer = Trainer(config)
    return Policy(config, trainer.actor_spec(),
                  trainer.init_params(jax.random.key(seed))["actor"])


def flight(p, weights, steps=4, n=3):
    """Mean actions of n UAVs over `steps` steps from an episode start, (steps, n, A)."""
    obs = jax.random.normal(jax.random.key(9), (steps, n, p.spec.obs_size))
    hidden, actions = p.init_hidden(n), []
    for t in range(steps):
        action, hidden = p.act(obs[t], hidden, jnp.full(n, t == 0), weights=weights)
        actions.append(action)
    return np.stack(actions)


def test_each_region_flies_as_its_own_member(tmp_path, cli):
    hover, full, edge = policy(1), policy(2), policy(3)
    one = compose_by_regions([hover, full, edge], [("safety", 0.95), ("coverage", 0.2)])
    assert one.spec.conditioning == "experts" and one.spec.expert_regions == ((1, 0.95),
                                                                              (2, 0.2))
    assert one.config.expert_regions == "safety=0.95,coverage=0.2"
    for w, member in (([0.0, 1.0, 0.0], hover), ([0.01, 0.99, 0.0], hover),
                      ([0.2, 0.5, 0.3], full), ([0.0, 0.0, 1.0], full),
                      ([0.8, 0.1, 0.1], edge), ([0.1, 0.9, 0.0], edge)):
        np.testing.assert_allclose(flight(one, w), flight(member, w), atol=1e-5)
    assert not np.allclose(flight(hover, [0, 0, 1]), flight(full, [0, 0, 1]), atol=1e-3)

    # The CLI writes the same policy as a file that every flying path opens.
    for name, p in (("hover", hover), ("full", full), ("edge", edge)):
        p.save(tmp_path / f"{name}.policy")
    out = tmp_path / "one.policy"
    done = cli("compose", *(tmp_path / f"{n}.policy" for n in ("hover", "full", "edge")),
               "--where", "safety=0.95", "--where", "coverage=0.2", "--out", out)
    assert done.returncode == 0, done.stderr
    again = Policy.open(out)
    assert again.spec == one.spec
    np.testing.assert_array_equal(flight(again, [0.1, 0.1, 0.8]), flight(one, [0.1, 0.1, 0.8]))

    bad = cli("compose", tmp_path / "full.policy", tmp_path / "edge.policy", "--where",
              "speed=0.2", "--out", tmp_path / "x.policy")
    assert bad.returncode == 2 and "'speed' is not a reward component" in bad.stderr
    assert not (tmp_path / "x.policy").exists()


def test_members_that_cannot_be_one_network_are_refused():
    first = policy(1)
    for other, text in ((policy(2, "fc_size=16"), "fc_size differ"),
                        (policy(2, "env.num_obstacles=1"), "another env"),
                        (policy(2, "conditioning=film"), "conditioning \"film\""),
                        (policy(2, "weights=fixed"), "trained for fixed weights")):
        with pytest.raises(ConfigError, match=text):
            compose_by_regions([first, other], [("coverage", 0.2)])
    with pytest.raises(ConfigError, match=r"coverage's least weight must lie in \(0, 1\)"):
        compose_by_regions([first, policy(2)], [("coverage", 1.5)])
    with pytest.raises(ConfigError, match="K >= 2 members need K - 1 regions"):
        compose_by_regions([first, policy(2)], [])


def test_a_composed_policy_exports_with_every_member_state(tmp_path):
    from jaxuav.export import PARITY_TOLERANCE, export_policy

    one = compose_by_regions([policy(1), policy(2)], [("coverage", 0.2)])
    meta = export_policy(one, "jax", tmp_path / "one.jax", weights="0.1,0.1,0.8", batch=2)
    assert meta["parity_check"]["max_abs_action_difference"] <= PARITY_TOLERANCE
    assert meta["hidden"]["sizes"] == [2 * one.spec.rnn_size] * 2  # (h, c), both members'
