"""Exported policies (jax.export and ONNX) act as `Policy.act` does: on 10,000 recorded
observations of evaluation episodes, hidden states carried and reset, for the default LSTM
run, a GRU run, frame stacking, a conditioned run at two ω and with the safety filter; an
episode flown through the file ends as the native one; the file runs in a process without
jaxuav; bad input is refused with nothing written. The ONNX cases need the deploy extra
(skipped without it; CI runs them in a virtual environment of their own)."""

import functools
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import stored_jit
from jaxuav.config import ConfigError, load
from jaxuav.export import PARITY_TOLERANCE, export, main, run_exported
from jaxuav.host import session as runner
from jaxuav.policy import Policy, PolicyLoadError

ROOT = Path(__file__).resolve().parents[2]
CELLS = ROOT / "benchmarks" / "results" / "experiments" / "cells"
RUNS = {"lstm": CELLS / "base-s0", "gru": CELLS / "cell=gru,env.scenario=UAV-reduced-sensing-v0-s0",
        "frames": CELLS / "env.scenario=UAV-dynamic-v0,frames=4,rnn=none-s0"}
HAS_ONNX = all(importlib.util.find_spec(m) for m in ("jax2onnx", "onnxruntime"))
FORMATS = ["jax", pytest.param("onnx", marks=pytest.mark.skipif(
    not HAS_ONNX, reason="the deploy extra (jax2onnx, onnxruntime) is not installed"))]
OBSERVATIONS = 10_000


@functools.lru_cache(maxsize=8)
def recording(source: str, weights: tuple | None, shielded: bool):
    """(obs (T, N, O), starts (T, N), actions (T, N, A)) of the policy's mean action flown
    in its env with auto-reset for ceil(10,000 / N) steps: what `Policy.act` did, the filter
    applied where asked."""
    from jaxuav.env import AutoResetWrapper

    policy = policy_of(source)
    env, params = policy.env, policy.config.env_params()
    w = policy.weights(list(weights) if weights else None)
    params = policy.env_params_for(params, w)
    wrapped = AutoResetWrapper(env)
    steps = -(-OBSERVATIONS // env.num_agents)
    fn = policy.rollout_fn(True, w)
    settings = policy.shield.settings(policy.config.safety.settings()) if shielded else None

    @jax.jit
    def run(key):
        obs, state = wrapped.reset(key, params)

        def body(loop, k):
            obs, state, hidden, starts = loop
            action, hidden = fn(k, obs, hidden, starts)
            if shielded:
                action = policy.shield.apply(env, params, settings, obs, action)
            obs2, state, _, done, _ = wrapped.step(k, state, action, params)
            return (obs2, state, hidden, done), (obs, starts, action)

        start = jnp.ones(env.num_agents, bool)
        _, out = jax.lax.scan(body, (obs, state, policy.init_hidden(env.num_agents), start),
                              jax.random.split(key, steps))
        return out

    return tuple(np.asarray(x) for x in run(jax.random.key(1000)))


@functools.lru_cache(maxsize=8)
def policy_of(source: str) -> Policy:
    return Policy.open(source)


@pytest.fixture(scope="module")
def conditioned(tmp_path_factory) -> str:
    out = tmp_path_factory.mktemp("export") / "conditioned"
    assert runner.run(load("smoke", ["weights=conditioned"]), out, progress=False) == 0
    return str(out)


def replay(fmt: str, path: Path, obs, starts, batch: int) -> np.ndarray:
    """The exported file's actions over a recording, its hidden state carried, `batch` UAVs
    per call (each UAV's own hidden state)."""
    meta = json.loads(path.with_name(path.name + ".json").read_text())
    decide = run_exported(fmt, path.read_bytes())
    n = obs.shape[1]
    hidden = [[np.zeros((batch, h), np.float32) for h in meta["hidden"]["sizes"]]
              for _ in range(n // batch)]
    actions = np.zeros(obs.shape[:2] + (3,), np.float32)
    for t in range(obs.shape[0]):
        for g in range(n // batch):
            rows = slice(g * batch, (g + 1) * batch)
            out = decide(obs[t, rows], starts[t, rows], *hidden[g])
            actions[t, rows], hidden[g] = out[0], list(out[1:])
    return actions


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("case", ["lstm", "gru", "frames", "lstm+filter"])
def test_exported_actions_equal_the_policy_on_10000_recorded_observations(case, fmt, tmp_path):
    name, _, shield = case.partition("+")
    source = str(RUNS[name])
    obs, starts, actions = recording(source, None, bool(shield))
    assert obs.shape[0] * obs.shape[1] >= OBSERVATIONS and starts[1:].any()  # resets inside
    path = tmp_path / f"policy.{fmt}"
    batch = 1 if name == "lstm" else obs.shape[1]  # one UAV per call, and the whole team
    before = dict(vars(jnp))
    meta = export(source, fmt, path, shielded=bool(shield), batch=batch)
    # jax2onnx left jnp.cumsum replaced, which broke the safety filter later in the process.
    assert all(vars(jnp)[k] is v for k, v in before.items()), "jax.numpy left changed"
    assert meta["parity_check"]["max_abs_action_difference"] <= PARITY_TOLERANCE
    got = replay(fmt, path, obs, starts, batch)
    assert float(np.max(np.abs(got - actions))) <= PARITY_TOLERANCE


@pytest.mark.parametrize("fmt", FORMATS)
def test_a_conditioned_run_exports_for_the_weights_asked(conditioned, fmt, tmp_path):
    for w in ((0.8, 0.1, 0.1), (0.1, 0.1, 0.8)):
        obs, starts, actions = recording(conditioned, w, False)
        path = tmp_path / f"policy-{w[0]}.{fmt}"
        meta = export(conditioned, fmt, path, weights=",".join(map(str, w)),
                      batch=obs.shape[1])
        assert np.allclose(meta["weights"], w) and meta["conditioned"]
        got = replay(fmt, path, obs, starts, obs.shape[1])
        assert float(np.max(np.abs(got - actions))) <= PARITY_TOLERANCE
    # The file flies the ω it was exported for: another ω's actions differ.
    other, other_starts, acted = recording(conditioned, (0.1, 0.8, 0.1), False)
    got = replay(fmt, path, other, other_starts, other.shape[1])
    assert float(np.max(np.abs(got - acted))) > 1e-3


@pytest.mark.parametrize("fmt", FORMATS)
def test_an_episode_flown_through_the_file_ends_as_the_native_one(fmt, tmp_path):
    source = str(RUNS["lstm"])
    policy = policy_of(source)
    env, params = policy.env, policy.config.env_params()
    path = tmp_path / f"team.{fmt}"
    export(source, fmt, path, batch=env.num_agents)
    decide = run_exported(fmt, path.read_bytes())
    step, reset = stored_jit(env.step), stored_jit(env.reset)

    def fly(act):
        obs, state = reset(jax.random.key(7), params)
        starts = np.ones(env.num_agents, bool)
        for t in range(int(params.max_steps)):
            action = act(np.asarray(obs), starts)
            obs, state, _, done, info = step(jax.random.key(t), state, jnp.asarray(action),
                                             params)
            starts = np.zeros(env.num_agents, bool)
            if bool(info["terminated"]) or bool(info["truncated"]):
                return state, t
        return state, t

    hidden = [policy.init_hidden(env.num_agents)]
    native = [np.zeros((env.num_agents, h.shape[-1]), np.float32)
              for h in jax.tree.leaves(hidden[0])]

    def by_policy(obs, starts):
        action, hidden[0] = policy.act(jnp.asarray(obs), hidden[0], jnp.asarray(starts),
                                       shielded=False)
        return action

    def by_file(obs, starts):
        out = decide(obs, starts, *native)
        native[:] = out[1:]
        return out[0]

    (a, ta), (b, tb) = fly(by_policy), fly(by_file)
    assert ta == tb
    np.testing.assert_array_equal(np.asarray(a.arrived), np.asarray(b.arrived))
    np.testing.assert_array_equal(np.asarray(a.crashed), np.asarray(b.crashed))
    np.testing.assert_allclose(np.asarray(a.pos), np.asarray(b.pos), atol=1e-3)


@pytest.mark.parametrize("fmt", FORMATS)
def test_the_file_runs_in_a_process_that_does_not_import_jaxuav(fmt, tmp_path):
    path = tmp_path / f"policy.{fmt}"
    meta = export(str(RUNS["lstm"]), fmt, path)
    runner_code = {
        "jax": "import jax; f = jax.export.deserialize(bytearray(open(P, 'rb').read())); "
               "run = lambda *a: f.call(*a)",
        "onnx": "import onnxruntime as ort; s = ort.InferenceSession(P); "
                "run = lambda *a: s.run(None, dict(zip([i.name for i in s.get_inputs()], a)))",
    }[fmt]
    sizes = meta["hidden"]["sizes"]
    code = (f"import sys, numpy as np; P = {str(path)!r}; {runner_code}; "
            f"out = run(np.zeros((1, {meta['inputs'][0]['shape'][1]}), np.float32), "
            f"np.ones(1, bool), *[np.zeros((1, h), np.float32) for h in {sizes}]); "
            f"assert np.asarray(out[0]).shape == (1, 3) and 'jaxuav' not in sys.modules; "
            f"print('ok')")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=tmp_path)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-2000:]


def test_the_description_names_every_input_and_the_observation_layout(tmp_path):
    path = tmp_path / "policy.jax"
    meta = export(str(RUNS["lstm"]), "jax", path)
    assert [i["name"] for i in meta["inputs"]] == ["obs", "episode_start", "hidden_0",
                                                  "hidden_1"]
    layout = meta["observation"]
    assert layout["size"] == meta["inputs"][0]["shape"][1] == 94
    blocks = {b["name"]: b for b in layout["blocks"]}
    assert blocks["position"]["offset"] == 0 and blocks["rays"]["size"] == layout["R"]
    assert sum(b["size"] for b in layout["blocks"]) == layout["size"]
    assert "max_accel = 4 m/s^2" in meta["outputs"][0]["meaning"]
    assert meta["run"]["env"] == "UAV-v0" and meta["hidden"]["cell"] == "lstm"


def test_bad_exports_are_refused_and_write_nothing(tmp_path, capsys, monkeypatch):
    out = tmp_path / "x.onnx"
    assert main([str(RUNS["lstm"]), "--format", "tflite", "--out", str(out)]) == 2
    assert "--format: unknown 'tflite'; allowed: onnx, jax" in capsys.readouterr().err
    assert main([str(RUNS["lstm"]), "--format", "jax", "--out", str(out),
                 "--weights", "0.2,0.3,0.5"]) == 2
    assert "trained with the fixed weights" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    with pytest.raises(PolicyLoadError):
        export(tmp_path / "empty", "jax", out)
    for module in ("jax2onnx", "onnxruntime"):  # as if the deploy extra were not installed
        monkeypatch.setitem(sys.modules, module, None)
    with pytest.raises(ConfigError, match=r"pip install 'jaxuav\[deploy\]'"):
        export(str(RUNS["lstm"]), "onnx", out)
    assert not any(tmp_path.glob("x.onnx*"))


def test_missions_without_their_extra_say_how_to_install_it(tmp_path, capsys, monkeypatch):
    from jaxuav.mission import main as mission

    for module in ("pymap3d", "pymavlink"):  # as if the mission extra were not installed
        monkeypatch.setitem(sys.modules, module, None)

    assert mission([str(RUNS["lstm"]), "--origin", "47.4,8.5,488", "--out",
                    str(tmp_path / "m")]) == 2
    assert "pip install 'jaxuav[mission]'" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()
