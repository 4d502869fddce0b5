"""Every command's arguments are checked before anything runs: a bad value exits 2 with a
message naming the argument and what is allowed, and nothing is written. And a registered env
that is not the UAV world trains, evaluates and loads through the commands."""

import json

import jax
import numpy as np
import pytest

from jaxuav.policy import Policy
from jaxuav.registry import make_env

# A few seconds of training on any env: tiny networks, a few updates.
SMALL = ["total_timesteps=512", "num_envs=4", "num_steps=32", "fc_size=16", "rnn_size=8",
         "update_epochs=1", "num_minibatches=2", "chunk_length=16", "updates_per_chunk=4",
         "checkpoint_every=4"]


def refused(cli, tmp_path, *args) -> str:
    """Run a command that must refuse its arguments: exit 2, nothing written; its stderr."""
    before = sorted(tmp_path.rglob("*"))
    try:
        result = cli(*args)
        code, err = result.returncode, result.stderr
    except SystemExit as exit_:  # argparse refuses before main's body runs
        code, err = exit_.code, ""
    assert code == 2, (args, code)
    assert sorted(tmp_path.rglob("*")) == before, args  # nothing written
    return err


BAD = [  # (command, arguments, text the message must hold)
    ("train", ["lrr=1"], "did you mean 'lr'"),
    ("train", ["env.id=Nope"], "not a registered env"),
    ("train", ["env.id=Rendezvous-v0", "env.num_uavs=4"], "env.num_uavs: unknown key"),
    ("train", ["--max-updates", "-1"], ">= 0"),
    ("train", ["--help-config", "Nope"], "not a registered env"),
    ("evaluate", ["{run}", "--episodes", "0"], ">= 1"),
    ("evaluate", ["{run}", "--seed", "-1"], ">= 0"),
    ("evaluate", ["{run}", "--num-uavs", "0"], ">= 1"),
    ("evaluate", ["{missing}"], "does not exist"),
    ("demo", ["--num-uavs", "0"], ">= 1"),
    ("demo", ["--seed", "x"], "integer"),
    ("experiments.__main__", ["ctde-vs-independent", "--seeds", "0"], ">= 1"),
    ("experiments.__main__", ["ctde-vs-independent", "--cell-cpus", "-1"], "> 0"),
]


@pytest.mark.parametrize("command,args,text", BAD, ids=[f"{b[0]} {' '.join(b[1])}" for b in BAD])
def test_bad_arguments_exit_2_naming_the_argument(cli, tmp_path, capsys, command, args, text):
    run = tmp_path / "run"
    run.mkdir()
    args = [a.format(run=run, missing=tmp_path / "missing") for a in args]
    err = refused(cli, tmp_path, command, *args, "--out", tmp_path / "out") \
        if command in ("train", "demo") else refused(cli, tmp_path, command, *args)
    err += capsys.readouterr().err
    assert text in err, err


@pytest.mark.parametrize("env_id", [
    "Rendezvous-v0", pytest.param("MPE-simple-spread-discrete-v3", marks=pytest.mark.slow)])
def test_a_registered_env_trains_evaluates_and_loads_through_the_commands(cli, tmp_path,
                                                                          env_id):
    run = tmp_path / "run"
    trained = cli("train", f"env.id={env_id}", *SMALL, "--out", run, "--no-progress")
    assert trained.returncode == 0, trained.stderr[-2000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["env"] == env_id and summary["updates"] == 4
    evaluated = cli("evaluate", run, "--episodes", "8")
    assert evaluated.returncode == 0, evaluated.stderr[-2000:]
    metrics = json.loads((run / "eval" / "metrics.json").read_text())
    assert metrics["env"] == env_id
    # No safety filter or planner fits these envs: the policy against random actions.
    assert set(metrics["results"]) == {"policy_mean", "policy_stochastic", "random"}
    policy = Policy.load(run)
    env = make_env(policy.config)
    assert (policy.spec.obs_size, policy.spec.action_size) == (env.obs_size, env.action_size)
    obs, _ = env.reset(jax.random.key(0), policy.config.env_params())
    action, _ = policy.act(obs, policy.init_hidden(env.num_agents),
                           jax.numpy.ones(env.num_agents, bool))
    assert action.shape == (env.num_agents, env.action_size)
    # MPE's discrete moves: a categorical actor, whose decision is a one-hot row per agent.
    categorical = env.action_spec(policy.config.env_params()).categorical
    assert categorical == (env_id == "MPE-simple-spread-discrete-v3")
    assert policy.spec.head == ("categorical" if categorical else "gaussian")
    if categorical:
        np.testing.assert_array_equal(np.sort(np.asarray(action), -1)[:, :-1], 0.0)
        np.testing.assert_array_equal(np.asarray(action).sum(-1), 1.0)
