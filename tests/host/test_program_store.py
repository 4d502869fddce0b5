"""The program store (`jaxuav.program_store`): a program traced once is read back by every
later process instead of being traced again, runs bit for bit as the traced one, and is keyed
on everything its trace depends on; a damaged entry is traced again and replaced, a program
that cannot be exported is compiled as it is, and the folder stays bounded. And the suite
mends the damage a killed process can leave in XLA's capped cache."""

import functools
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import metric_rows
from jax.tree_util import Partial

from jaxuav import program_store
from jaxuav.baselines import reference
from jaxuav.envs.uav import UAVEnv
from jaxuav.envs.uav.safety import ShieldParams, Shielded
from jaxuav.program_store import compile_program, function_identity, named, tree_identity


class Traced:
    """A program with a tree in and out, a donated input, a key and a Python float, that
    counts how often it is traced."""

    def __init__(self):
        self.traces = 0

    def __call__(self, state, scale):
        self.traces += 1
        noise = jax.random.normal(state["key"], state["x"].shape)
        return {"key": jax.random.split(state["key"])[0], "x": state["x"] * scale + noise}, \
            (jnp.sum(state["x"]), None)


def fresh_args():
    return {"key": jax.random.key(3), "x": jnp.arange(6.0).reshape(2, 3)}, 0.5


def outputs_equal(a, b) -> bool:
    bits = lambda x: jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x
    return jax.tree.structure(a) == jax.tree.structure(b) and all(
        np.array_equal(bits(x), bits(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_a_stored_program_is_read_back_not_traced_and_runs_as_the_traced_one(tmp_path):
    fn = Traced()
    first = compile_program(fn, fresh_args(), "id", donate_argnums=(0,), root=tmp_path)
    assert fn.traces == 1 and len(list(tmp_path.glob("*.program"))) == 1
    again = compile_program(fn, fresh_args(), "id", donate_argnums=(0,), root=tmp_path)
    assert fn.traces == 1  # read back, not traced
    native = jax.jit(Traced())(*fresh_args())
    state, scale = fresh_args()
    out = again(state, scale)
    assert outputs_equal(out, native) and outputs_equal(first(*fresh_args()), native)
    assert out[1][1] is None  # the output's tree, None leaves included
    assert state["x"].is_deleted()  # the donated input was consumed


def test_another_identity_input_type_or_source_is_another_program(tmp_path, monkeypatch):
    fn = Traced()
    compile_program(fn, fresh_args(), "id", root=tmp_path)
    compile_program(fn, fresh_args(), "other id", root=tmp_path)
    state, _ = fresh_args()
    compile_program(fn, (state, jnp.float32(0.5)), "id", root=tmp_path)  # not weak-typed
    compile_program(fn, ({**state, "x": jnp.zeros((3, 3))}, 0.5), "id", root=tmp_path)
    assert fn.traces == 4 and len(list(tmp_path.glob("*.program"))) == 4
    monkeypatch.setattr(program_store, "_source", lambda owners: "other code")
    compile_program(fn, fresh_args(), "id", root=tmp_path)
    assert fn.traces == 5
    compile_program(fn, fresh_args(), None, root=tmp_path)  # no identity: never stored
    assert fn.traces == 6 and len(list(tmp_path.glob("*.program"))) == 5


def test_a_damaged_entry_is_traced_again_and_replaced(tmp_path):
    fn = Traced()
    compile_program(fn, fresh_args(), "id", root=tmp_path)
    (entry,) = tmp_path.glob("*.program")
    entry.write_bytes(entry.read_bytes()[:1000])  # torn
    out = compile_program(fn, fresh_args(), "id", root=tmp_path)(*fresh_args())
    assert fn.traces == 2 and outputs_equal(out, jax.jit(Traced())(*fresh_args()))
    compile_program(fn, fresh_args(), "id", root=tmp_path)
    assert fn.traces == 2  # the replaced entry reads back


def test_a_program_with_a_host_callback_is_compiled_as_it_is(tmp_path):
    seen = []

    def fn(x):
        jax.debug.callback(lambda v: seen.append(float(v)), x.sum())
        return x * 2

    out = compile_program(fn, (jnp.ones(3),), "id", root=tmp_path)(jnp.ones(3))
    jax.effects_barrier()
    assert np.array_equal(out, 2 * np.ones(3)) and seen == [3.0]
    assert not list(tmp_path.glob("*.program"))


def test_the_folder_keeps_the_most_recently_used(tmp_path, monkeypatch):
    monkeypatch.setattr(program_store, "MAX_ENTRIES", 2)
    fn = Traced()
    for n in (1, 2, 3):
        compile_program(fn, ({"key": jax.random.key(0), "x": jnp.zeros(n)}, 0.5), "id",
                        root=tmp_path)
    assert len(list(tmp_path.glob("*.program"))) == 2
    compile_program(fn, ({"key": jax.random.key(0), "x": jnp.zeros(3)}, 0.5), "id",
                    root=tmp_path)
    assert fn.traces == 3  # the newest was kept


def _module_level(key, obs):
    return obs


def test_functions_have_identities_only_where_every_process_would_find_them_alike():
    scale = 2.0
    assert function_identity(_module_level) is None  # the tests' module is not jaxuav's
    assert function_identity(reference.random_action) == "jaxuav.baselines.reference.random_action"
    assert function_identity(lambda key, obs: obs * scale) is None
    assert function_identity(named(lambda key, obs: obs * scale, "times two")) == "times two"
    assert function_identity(functools.partial(reference.random_action, action_size=3)) != \
        function_identity(functools.partial(reference.random_action, action_size=4))
    assert function_identity(functools.partial(reference.random_action, object())) is None
    random3 = Partial(reference.random_policy(3))  # jax keeps the partial in a shim
    assert tree_identity((random3, jnp.zeros(2))) != \
        tree_identity((Partial(reference.random_policy(4)), jnp.zeros(2)))
    assert tree_identity((Partial(lambda key, obs: obs), jnp.zeros(2))) is None
    assert tree_identity(({"a": jnp.zeros(2)}, object())) is None  # not an input a program takes
    assert tree_identity({"a": 1.0, "b": jnp.zeros(2)}) != tree_identity({"a": 1.0, "c": 0.0})


def test_wrappers_that_differ_show_differently():
    env = UAVEnv(num_uavs=2)
    loose = Shielded(env, ShieldParams(braking=1.0))
    assert loose != Shielded(env) and repr(loose) != repr(Shielded(env))
    assert "braking=1.0" in repr(loose) and repr(Shielded(env)).startswith("Shielded(env=UAVEnv(")


@pytest.mark.slow
def test_a_run_in_a_fresh_process_reads_the_programs_another_left(tmp_path):
    """Two processes train the smoke config and fly the policy and a planner: the second
    traces none of the programs and gives the same numbers."""
    script = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        from jaxuav import program_store
        program_store.folder = lambda: Path({str(tmp_path / "programs")!r})  # XLA's: the suite's
        from jaxuav.config import load
        from jaxuav.host.session import run
        traced, export = [], program_store._export
        program_store._export = lambda *args: traced.append(1) or export(*args)
        assert run(load("smoke"), Path(sys.argv[1]), progress=False) == 0
        import jax, json
        from jaxuav.baselines.reference import reference_policy
        from jaxuav.evaluation import rollout_stats
        from jaxuav.policy import Policy
        policy = Policy.load(Path(sys.argv[1]))
        env, params = policy.env, policy.config.env_params()
        flown = policy.rollout(env, params, jax.random.key(5), 8)  # through the filter
        planned = rollout_stats(env, reference_policy(env, params), jax.random.key(5), 8, params)
        print("returns", json.dumps([flown["return"].tolist(), planned["return"].tolist()]))
        print("traced", len(traced))
    """)
    returns = []
    for i in (1, 2):
        done = subprocess.run([sys.executable, "-c", script, str(tmp_path / f"run{i}")],
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-2000:]
        # init, one chunk size, the policy's rollout and the planner's
        assert f"traced {4 if i == 1 else 0}\n" in done.stdout
        returns.append(next(line for line in done.stdout.splitlines()
                            if line.startswith("returns")))
    assert metric_rows(tmp_path / "run1") == metric_rows(tmp_path / "run2")
    assert returns[0] == returns[1]  # the rollouts read back run as the traced ones


def test_the_suite_mends_a_compilation_cache_entry_left_half_written(tmp_path):
    """An entry without its access time stops every later write of JAX's capped cache (its
    eviction reads every entry's); the suite removes such halves before it starts."""
    from jax._src.lru_cache import LRUCache

    from conftest import mend_compilation_cache

    cache = LRUCache(str(tmp_path), max_size=2 ** 20)
    cache.put("a", b"compiled")
    (tmp_path / "b-cache").write_bytes(b"killed before its access time was written")
    with pytest.raises(FileNotFoundError):
        cache.put("c", b"compiled")
    (tmp_path / "d-atime").write_bytes(b"")
    assert mend_compilation_cache(tmp_path) == ["b-cache", "d-atime"]
    cache.put("c", b"compiled")
    assert cache.get("a") == cache.get("c") == b"compiled"
