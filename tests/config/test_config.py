"""Bad configs fail before anything compiles, with messages that name the key."""

import pytest

from jaxuav.config import Config, ConfigError, from_dict, load

BAD = [
    (["lrr=1e-3"], "lrr", "did you mean 'lr'"),
    (["env.num_uav=4"], "env.num_uav", "did you mean 'env.num_uavs'"),
    (["critic=central"], "critic", "centralised, local"),
    (["rnn=lstm"], "rnn", "both, actor, critic, none"),
    (["cell=rnn"], "cell", "lstm, gru"),
    (["lr=0"], "lr", "> 0"),
    (["lr=fast"], "lr", "expected a number"),
    (["num_envs=0"], "num_envs", ">= 1"),
    (["num_envs=2.5"], "num_envs", "expected an integer"),
    (["gamma=1.5"], "gamma", "(0, 1]"),
    (["gamma=0"], "gamma", "(0, 1]"),
    (["clip_eps=0"], "clip_eps", "> 0"),
    (["num_minibatches=3", "chunk_length=0"], "num_minibatches",
     "does not divide the 16 training sequences"),
    (["num_minibatches=7", "chunk_length=50"], "num_minibatches",
     "does not divide the 64 training sequences"),
    (["chunk_length=30"], "chunk_length", "does not divide num_steps=200"),
    (["chunk_length=-1"], "chunk_length", ">= 0"),
    (["total_timesteps=100"], "total_timesteps", "less than one update"),
    (["env.max_steps=0"], "env.max_steps", ">= 1"),
    (["env.reward_weights=[0,0,0]"], "env.reward_weights", "not all zero"),
    (["env.reward_weights=[1,-1,1]"], "env.reward_weights", ">= 0"),
    (["env.reward_weights=[1,1]"], "env.reward_weights", "list of 3 numbers"),
    (["anneal_lr=maybe"], "anneal_lr", "true or false"),
    (["env.num_uavs=0"], "env.num_uavs", ">= 1"),
    (["env.wind_std=-1"], "env.wind_std", ">= 0"),
    (["lr"], "lr", "key=value"),
    # Non-finite numbers are never meaningful here: each is refused by key.
    (["env.sensing_radius=inf"], "env.sensing_radius", "finite"),
    (["env.arena_size=nan"], "env.arena_size", "finite"),
    (["env.wind_mean=[0,inf,0]"], "env.wind_mean", "finite"),
    (["env.obstacle_height=[15,-inf]"], "env.obstacle_height", "finite"),
    (["env.max_speed_h=-inf"], "env.max_speed_h", "finite"),
    (["lr=inf"], "lr", "finite"),
    (["gae_lambda=nan"], "gae_lambda", "finite"),
    (["init_log_std=-inf"], "init_log_std", "finite"),
    (["max_grad_norm=inf"], "max_grad_norm", "finite"),
    (["loss_weighting=trajectory"], "loss_weighting", "episode"),
    (["episode_min_steps=0"], "episode_min_steps", ">= 1"),
]


@pytest.mark.parametrize("overrides,key,text", BAD, ids=[b[0][0] for b in BAD])
def test_bad_config_names_the_key(overrides, key, text):
    with pytest.raises(ConfigError) as err:
        load(None, overrides)
    message = str(err.value)
    assert key in message and text in message


def test_all_problems_reported_at_once():
    with pytest.raises(ConfigError) as err:
        load(None, ["lrr=1", "num_envs=0", "critic=x", "gamma=2"])
    assert len(err.value.problems) == 4


def test_defaults_are_the_default_file_and_round_trip():
    assert load("configs/default.toml") == Config()
    c = load("configs/paper.toml", ["env.num_uavs=8", "env.reward_weights=[1,2,0.5]"])
    assert from_dict(c.to_dict()) == c
    assert c.ent_coef == 0.1 and c.num_updates == 625
    assert c.env_params().reward_weights.tolist() == [1.0, 2.0, 0.5]


def test_every_shipped_config_loads():
    import pathlib
    paths = sorted((pathlib.Path(__file__).resolve().parents[2] / "configs").glob("*.toml"))
    assert len(paths) >= 3  # found wherever pytest runs from
    for path in paths:
        load(path)


def test_missing_config_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load(tmp_path / "nope.toml")
