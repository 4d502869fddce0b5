"""Two conditioned policies trained apart, flown as one split by a weight
(`jaxuav.policy.compose`, `jaxuav compose`)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import CONFIGS
from jaxuav.config import ConfigError, load
from jaxuav.mappo.trainer import Trainer
from jaxuav.policy import Policy, split_by_weight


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


def test_each_side_of_the_split_flies_as_its_own_policy(tmp_path, cli):
    low, high = policy(1), policy(2)
    both = split_by_weight(low, high, "coverage", at=0.2)
    assert both.spec.conditioning == "experts" and both.config.expert_split == "coverage"
    for w, member in (([0.8, 0.1, 0.1], low), ([0.0, 1.0, 0.0], low),
                      ([0.2, 0.5, 0.3], high), ([0.0, 0.0, 1.0], high)):
        np.testing.assert_allclose(flight(both, w), flight(member, w), atol=1e-5)
    assert not np.allclose(flight(low, [0, 0, 1]), flight(high, [0, 0, 1]), atol=1e-3)

    # The CLI writes the same policy as a file that every flying path opens.
    low.save(tmp_path / "low.policy"), high.save(tmp_path / "high.policy")
    out = tmp_path / "both.policy"
    done = cli("compose", tmp_path / "low.policy", tmp_path / "high.policy", "--split",
               "coverage", "--at", "0.2", "--out", out)
    assert done.returncode == 0, done.stderr
    again = Policy.open(out)
    assert again.spec == both.spec
    np.testing.assert_array_equal(flight(again, [0.1, 0.1, 0.8]), flight(both, [0.1, 0.1, 0.8]))

    bad = cli("compose", tmp_path / "low.policy", tmp_path / "high.policy", "--split",
              "speed", "--at", "0.2", "--out", tmp_path / "x.policy")
    assert bad.returncode == 2 and "'speed' is not a reward component" in bad.stderr
    assert not (tmp_path / "x.policy").exists()


def test_members_that_cannot_be_one_network_are_refused():
    low = policy(1)
    for other, text in ((policy(2, "fc_size=16"), "fc_size differ"),
                        (policy(2, "env.num_obstacles=1"), "different envs"),
                        (policy(2, "conditioning=film"), "conditioning \"film\""),
                        (policy(2, "weights=fixed"), "trained for fixed weights")):
        with pytest.raises(ConfigError, match=text):
            split_by_weight(low, other, "coverage", 0.2)
    with pytest.raises(ConfigError, match=r"at: the split's weight must lie in \(0, 1\)"):
        split_by_weight(low, policy(2), "coverage", 1.5)
