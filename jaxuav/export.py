"""`jaxuav export RUN --format onnx|jax --out FILE`: a trained policy as one self-contained
file for onboard inference, with its recurrent state as explicit input and output.

    jaxuav export RUN_DIR --format onnx --out policy.onnx [--seed-index K] [--weights a,b,c]
                  [--shield] [--batch B]

RUN_DIR is a run directory or a saved policy file (`Policy.save`, an experiment's cell). The
file computes one decision of B UAVs (default 1: one UAV, as a companion computer runs it):

    inputs   obs (B, O) float32, the env's observation rows; episode_start (B,) bool, True
             at a UAV's first step (its recurrent state is reset inside); hidden_0 ...
             hidden_{H-1} (B, size) float32, the recurrent state the previous call returned
             (zeros at the start; a policy without a recurrent layer has none)
    outputs  action (B, A) float32 in [-1, 1] (the Gaussian's mean, or for an env with
             discrete actions the most likely choice one-hot, i.e. what
             `Policy.act(..., deterministic=True)` gives); hidden_0_out ... hidden_{H-1}_out

A weight-conditioned policy is exported for one ω (`--weights`, default the run's
env.reward_weights), baked into the file; a fixed-weight run has its own and refuses
`--weights`. `--shield` puts the env's safety filter behind the actor (it is a fixed number
of projection sweeps, so it exports with it), with the run's filter settings.

Formats: "jax" is `jax.export` (a serialised StableHLO program that any JAX process can run
with `jax.export.deserialize`, without jaxuav); "onnx" goes through jax2onnx (the `deploy`
extra) and is checked with onnxruntime once written. Beside the file, FILE.json describes
the inputs and outputs, the observation layout (names, offsets, scales, from `ObsLayout`),
the action's meaning and scale, the hidden state, and the run it came from. Both files are
written atomically: a failed export leaves nothing half-written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxuav import rundir
from jaxuav.commands import non_negative_int, positive_int
from jaxuav.config import ConfigError
from jaxuav.env.conditioning import append_weights
from jaxuav.policy import Policy, PolicyLoadError

FORMATS = ("onnx", "jax")
INSTALL_DEPLOY = "pip install 'jaxuav[deploy]'"
PARITY_TOLERANCE = 1e-5  # max |exported - Policy.act| the export checks and the tests assert


class Decision:
    """One deterministic decision of `policy` for `batch` UAVs as a pure function of arrays:
    fn(obs, episode_start, *hidden) -> (action, *hidden) (see the module docstring)."""

    def __init__(self, policy: Policy, weights=None, shielded: bool = False, batch: int = 1):
        if weights is not None and not policy.conditioned:
            raise ConfigError([f"--weights: this run was trained with the fixed weights "
                               f"{list(np.asarray(policy.weights()).tolist())}; it is exported "
                               f"with them (leave --weights out)"])
        if shielded and policy.shield is None:
            raise ConfigError([f"--shield: no safety filter fits {policy.config.env.id}"])
        self.policy, self.shielded, self.batch = policy, shielded, batch
        self.weights = np.asarray(policy.weights(weights), np.float32)
        self.hidden0 = policy.init_hidden(batch)
        leaves, self.tree = jax.tree.flatten(self.hidden0)
        self.hidden_sizes = [int(x.shape[-1]) for x in leaves]
        self.obs_size = policy.spec.obs_size  # the env's rows; ω is appended inside
        self.action_size = policy.env.action_size
        actor, params, spec = policy.spec.build(), policy.params, policy.spec
        weights_in = jnp.asarray(self.weights if spec.num_weights else np.zeros(0, np.float32))
        env, env_params = policy.env, policy.config.env_params()
        settings = policy.shield.settings(policy.config.safety.settings()) if shielded else None

        def fn(obs, episode_start, *hidden):
            x = append_weights(obs, weights_in) if spec.num_weights else obs
            dist, new = actor.apply(params, jax.tree.unflatten(self.tree, hidden), x[None],
                                    episode_start[None])
            action = jnp.clip(dist.mode()[0], -1.0, 1.0)
            if shielded:
                action = policy.shield.apply(env, env_params, settings, obs, action)
            return (action, *jax.tree.leaves(new))

        self.fn = fn

    def input_specs(self) -> list[jax.ShapeDtypeStruct]:
        b = self.batch
        return [jax.ShapeDtypeStruct((b, self.obs_size), jnp.float32),
                jax.ShapeDtypeStruct((b,), jnp.bool_),
                *(jax.ShapeDtypeStruct((b, h), jnp.float32) for h in self.hidden_sizes)]

    @property
    def input_names(self) -> list[str]:
        return ["obs", "episode_start", *(f"hidden_{i}" for i in range(len(self.hidden_sizes)))]

    @property
    def output_names(self) -> list[str]:
        return ["action", *(f"hidden_{i}_out" for i in range(len(self.hidden_sizes)))]

    def zero_hidden(self) -> list[np.ndarray]:
        return [np.zeros((self.batch, h), np.float32) for h in self.hidden_sizes]

    def describe(self, fmt: str, file: Path, source: str) -> dict:
        """The JSON written beside the exported file."""
        policy = self.policy
        env, params = policy.env, policy.config.env_params()
        b = self.batch
        inputs = [{"name": "obs", "shape": [b, self.obs_size], "dtype": "float32",
                   "meaning": "one observation row per UAV, as the env gives it"},
                  {"name": "episode_start", "shape": [b], "dtype": "bool",
                   "meaning": "True at a UAV's first step: its recurrent state is reset"}]
        inputs += [{"name": f"hidden_{i}", "shape": [b, h], "dtype": "float32",
                    "meaning": f"recurrent state part {i} of the {policy.spec.cell} actor, as "
                               f"the previous call returned it (zeros at the start)"}
                   for i, h in enumerate(self.hidden_sizes)]
        outputs = [{"name": "action", "shape": [b, self.action_size], "dtype": "float32",
                    "meaning": _action_meaning(env, params)}]
        outputs += [{"name": f"hidden_{i}_out", "shape": [b, h], "dtype": "float32",
                     "meaning": f"hidden_{i} to pass to the next call"}
                    for i, h in enumerate(self.hidden_sizes)]
        layout = getattr(env, "obs_layout", None)
        return {
            "format": fmt, "file": file.name, "batch": b,
            "inputs": inputs, "outputs": outputs,
            "observation": layout.describe(params) if layout is not None
            else {"size": self.obs_size},
            "hidden": {"cell": policy.spec.cell, "sizes": self.hidden_sizes},
            "weights": self.weights.tolist(), "conditioned": policy.conditioned,
            "shielded": self.shielded,
            "run": {"source": source, "checkpoint": policy.step, "env": policy.config.env.id,
                    "config": policy.config.to_dict()},
            "jax": jax.__version__,
        }


def _action_meaning(env, params) -> str:
    if hasattr(params, "max_accel"):
        return (f"acceleration command per axis (x, y, z) in [-1, 1], times max_accel = "
                f"{float(params.max_accel):g} m/s^2, applied for dt = {float(params.dt):g} s")
    if env.action_spec(params).categorical:
        return f"the env's discrete action, one-hot over its {env.action_size} choices"
    return "the env's action, in [-1, 1]"


def export(source, fmt: str, out, seed_index: int = 0, weights=None, shielded: bool = False,
           batch: int = 1) -> dict:
    """Write `out` (the exported decision of the policy at `source`, a run directory or a
    policy file) and `out`.json (its description); returns the description. Raises
    ConfigError (bad format, weights, missing dependency) or PolicyLoadError (no readable
    checkpoint) before anything is written."""
    _check_format(fmt)
    return export_policy(Policy.open(source, seed_index), fmt, out, weights, shielded, batch,
                         str(source))


def export_policy(policy: Policy, fmt: str, out, weights=None, shielded: bool = False,
                  batch: int = 1, source: str = "") -> dict:
    """`export` of a loaded policy."""
    _check_format(fmt)
    out = Path(out)
    decision = Decision(policy, weights, shielded, batch)
    data = _onnx_bytes(decision) if fmt == "onnx" else _jax_bytes(decision)
    meta = decision.describe(fmt, out, source)
    meta["parity_check"] = _check(decision, fmt, data)
    out.parent.mkdir(parents=True, exist_ok=True)
    rundir.write_atomic(out, data)
    rundir.write_json(out.with_name(out.name + ".json"), meta)
    return meta


def _check_format(fmt: str) -> None:
    if fmt not in FORMATS:
        raise ConfigError([f"--format: unknown {fmt!r}; allowed: {', '.join(FORMATS)}"])
    if fmt == "onnx":
        _need_onnx()


def _jax_bytes(decision: Decision) -> bytes:
    exported = jax.export.export(jax.jit(decision.fn))(*decision.input_specs())
    return bytes(exported.serialize())


def _onnx_bytes(decision: Decision) -> bytes:
    """jax2onnx converts the decision's jaxpr, traced with plain JAX first: jax2onnx's own
    tracing replaces jax.numpy functions, which distrax's distribution cannot go through; the
    jaxpr holds only primitives, which it converts (`_primitives_only`). It also leaves some
    of them replaced after it returns (jnp.cumsum by one that takes no positional axis, which
    broke the safety filter in the same process), so jax.numpy is put back as it was."""
    from jax2onnx import to_onnx

    closed = jax.make_jaxpr(decision.fn)(*decision.input_specs())
    before = dict(vars(jnp))
    try:
        model = to_onnx(_primitives_only(closed), decision.input_specs(),
                        input_names=decision.input_names, output_names=decision.output_names,
                        model_name="jaxuav_policy")
    finally:
        for name, value in before.items():
            if vars(jnp).get(name) is not value:
                setattr(jnp, name, value)
    return model.SerializeToString()


INLINED = ("pjit", "jit", "closed_call")  # calls whose bodies are evaluated in place
MAX_UNROLLED = 256  # scans up to this length are written out step by step for ONNX


def _primitives_only(closed):
    """fn(*args) evaluating a closed jaxpr primitive by primitive, with nested jit calls
    inlined, short scans unrolled, and JAX's `stack` written as the concatenation it is: the
    newest jax2onnx whose dependencies agree with jaxuav's checkpointer (0.13) predates that
    primitive."""
    from jax.extend.core import Literal

    def run(jaxpr, consts, args):
        env = dict(zip(jaxpr.constvars, consts)) | dict(zip(jaxpr.invars, args))

        def read(v):
            return v.val if isinstance(v, Literal) else env[v]

        for eqn in jaxpr.eqns:
            ins = [read(v) for v in eqn.invars]
            name = eqn.primitive.name
            if name == "stack":
                axis = eqn.params["axis"]
                outs = [jax.lax.concatenate([jax.lax.expand_dims(x, (axis,)) for x in ins],
                                            axis)]
            elif name in INLINED and "jaxpr" in eqn.params:
                inner = eqn.params["jaxpr"]
                outs = run(inner.jaxpr, inner.consts, ins)
            elif name == "scan" and eqn.params["length"] <= MAX_UNROLLED:
                outs = unrolled_scan(eqn.params, ins)
            else:
                outs = eqn.primitive.bind(*ins, **eqn.primitive.get_bind_params(eqn.params))
                outs = outs if eqn.primitive.multiple_results else [outs]
            env.update(zip(eqn.outvars, outs))
        return [read(v) for v in jaxpr.outvars]

    def unrolled_scan(params, ins):
        """A scan of fixed length written out step by step: onnxruntime runs the straight
        graph faster than the Loop a scan converts to (the safety filter's projection
        sweeps: 2.2 ms a decision as Loops, 0.8 ms unrolled, benchmarks/policy_latency.py)."""
        body, n_consts, n_carry = params["jaxpr"], params["num_consts"], params["num_carry"]
        consts, carry, xs = ins[:n_consts], ins[n_consts:n_consts + n_carry], \
            ins[n_consts + n_carry:]
        steps = range(params["length"])
        ys = []
        for t in (reversed(steps) if params["reverse"] else steps):
            x_t = [jax.lax.index_in_dim(x, t, 0, keepdims=False) for x in xs]
            out = run(body.jaxpr, body.consts, [*consts, *carry, *x_t])
            carry, y_t = out[:n_carry], out[n_carry:]
            ys.append(y_t)
        if params["reverse"]:
            ys.reverse()
        stacked = [jax.lax.concatenate([jax.lax.expand_dims(y[i], (0,)) for y in ys], 0)
                   for i in range(len(ys[0]))] if ys and ys[0] else []
        return [*carry, *stacked]

    return lambda *args: run(closed.jaxpr, closed.consts, args)


def run_exported(fmt: str, data: bytes):
    """fn(obs, episode_start, *hidden) -> [action, *hidden] of numpy arrays, from an exported
    file's bytes (what a user's program does, in a few lines, without jaxuav)."""
    if fmt == "jax":
        call = jax.jit(jax.export.deserialize(bytearray(data)).call)  # compiled once
        return lambda *args: [np.asarray(x) for x in call(*args)]
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.log_severity_level = 3  # errors only (not the converter's unused constants)
    session = ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
    names = [i.name for i in session.get_inputs()]
    return lambda *args: session.run(None, dict(zip(names, [np.asarray(a) for a in args])))


def _check(decision: Decision, fmt: str, data: bytes, steps: int = 64) -> dict:
    """The exported file against the decision it was made from, over `steps` steps of random
    observations with the hidden state carried (a start every 16 steps): max |difference|.
    Refuses to write a file above PARITY_TOLERANCE."""
    exported = run_exported(fmt, data)
    rng = np.random.default_rng(0)
    reference = jax.jit(decision.fn)
    h_ref, h_exp = decision.zero_hidden(), decision.zero_hidden()
    worst = 0.0
    for t in range(steps):
        obs = rng.normal(0.0, 0.5, (decision.batch, decision.obs_size)).astype(np.float32)
        start = np.full(decision.batch, t % 16 == 0)
        a_ref, *h_ref = [np.asarray(x) for x in reference(obs, start, *h_ref)]
        a_exp, *h_exp = exported(obs, start, *h_exp)
        worst = max(worst, float(np.max(np.abs(a_ref - a_exp))))
    if not worst <= PARITY_TOLERANCE:
        raise RuntimeError(f"export: the {fmt} file's actions differ from the policy's by "
                           f"{worst:.2e} > {PARITY_TOLERANCE:g}; nothing written")
    return {"steps": steps, "max_abs_action_difference": worst}


def _need_onnx() -> None:
    import importlib.util

    lacking = [m for m in ("jax2onnx", "onnxruntime") if importlib.util.find_spec(m) is None]
    if lacking:
        raise ConfigError([f"--format onnx needs {' and '.join(lacking)}: {INSTALL_DEPLOY}"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="jaxuav export", description=__doc__.split("\n")[0])
    ap.add_argument("run_dir", help="a run directory or a saved policy file")
    ap.add_argument("--format", required=True, help=f"one of {', '.join(FORMATS)}")
    ap.add_argument("--out", required=True, help="the file to write (and FILE.json beside it)")
    ap.add_argument("--seed-index", type=non_negative_int, default=0,
                    help="which trained seed of a num_seeds > 1 run")
    ap.add_argument("--weights", help="a weights=conditioned run: the ω to export it for")
    ap.add_argument("--shield", action="store_true",
                    help="put the env's safety filter behind the actor")
    ap.add_argument("--batch", type=positive_int, default=1,
                    help="UAVs per call (default 1: one UAV's decision)")
    args = ap.parse_args(argv)
    try:
        meta = export(args.run_dir, args.format, args.out, args.seed_index, args.weights,
                      args.shield, args.batch)
    except (ConfigError, PolicyLoadError, ValueError, RuntimeError) as err:  # parity failed
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {args.out} ({args.format}, {meta['batch']} UAV(s) per call, hidden "
          f"{meta['hidden']['sizes']}, parity {meta['parity_check']['max_abs_action_difference']:.1e}) "
          f"and {args.out}.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
