"""Shared test configuration and helpers.

Compiled programs are shared between tests: every test process (and every `python -m jaxuav...`
subprocess a test starts, which inherits the environment) uses one persistent XLA compilation
cache, kept between runs of the suite, so a program is compiled once, not once per process or
per run. The cache returns the very executable that was compiled, so results are unchanged.

Tests compile for compile time (`TEST_FLAGS`): XLA's backend optimisation and its expensive
LLVM passes off, and its older CPU fusion path. Nearly every test's programs are tiny and run
for well under a second, so compiling is what they cost: a test file's wall time halves
(benchmarks/RESULTS.md). Their results differ from XLA's defaults by float rounding only, and
every comparison a test makes is between runs compiled alike. Training amplifies rounding,
though (after 10 updates parameters differ by 1e-2), and a short weight-conditioned run learned
its weights less well under other flags. So a test that judges what a run learns is marked
`xla_defaults` and runs in a fresh interpreter under XLA's defaults, the flags the product runs
with (one interpreter for those of a file).

The environment tests jit-compile each distinct function once per module (module-scoped
fixtures); hypothesis examples then reuse those compiled functions, so per-example deadlines are
meaningless (the first example may include a compile) and are disabled.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

# The suite's interpreters (two workers, and the ~100 subprocesses its tests start) import the
# same modules, about 4,400 of the 20,000 installed (a quarter of the sources): each module's
# bytecode is written by the first to import it and read by the rest, even where the
# environment says not to write any (PYTHONDONTWRITEBYTECODE, under which every interpreter
# would compile all it imports again: 8 s instead of 3.5 s to import jaxuav.train). Compiling
# every installed module ahead (uv's --compile-bytecode) cost 83 s of CPU (benchmarks/RESULTS.md).
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
sys.dont_write_bytecode = False

# Keep XLA's CPU thread pool small on CI-sized machines (2 cores) unless the caller says otherwise.
DEFAULT_FLAGS = "--xla_cpu_multi_thread_eigen=false"
TEST_FLAGS = (DEFAULT_FLAGS + " --xla_backend_optimization_level=0"
              " --xla_llvm_disable_expensive_passes=true --xla_cpu_use_fusion_emitters=false")
UNDER_DEFAULTS = "JAXUAV_TEST_UNDER_XLA_DEFAULTS"  # set in the fresh interpreter of such a test
# The flags the suite was started with ("": none), kept for the test workers and the fresh
# interpreters, which inherit this process's XLA_FLAGS.
os.environ.setdefault("JAXUAV_TEST_CALLER_XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))
USER_XLA_FLAGS = os.environ["JAXUAV_TEST_CALLER_XLA_FLAGS"]
# A process started with flags of its own (a worker, a harness, an xla_defaults test) keeps
# them; every subprocess a test starts inherits them.
os.environ.setdefault("XLA_FLAGS", TEST_FLAGS)
# Compiled programs are kept between runs of the suite in the user's cache (XDG_CACHE_HOME, or
# ~/.cache: jaxuav/tests-xla), so a run compiles only the programs that changed since the last
# one: XLA's cache is keyed on the program, the XLA flags, the backend and the jaxlib release,
# and returns the very executable a compile would give. It is capped, least recently used out,
# where filelock is installed (the test extra has it). A cold run, as on a new machine:
# JAX_COMPILATION_CACHE_DIR=$(mktemp -d) pytest.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _user_cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(_user_cache / "jaxuav" / "tests-xla")
    if importlib.util.find_spec("filelock") is not None:  # JAX evicts under a file lock
        os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(2 ** 30))  # 1 GiB
# Programs that compile faster than this are compiled again rather than written and read back:
# the hundreds of tiny eager ones cost more in file traffic than in compiling.
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.3")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
TIMING = ("steps_per_s", "time_s")

settings.register_profile(
    "jaxuav",
    deadline=None,
    derandomize=True,  # reproducible examples: a failure reproduces on every run
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("jaxuav")


def metric_rows(run_dir: Path) -> list[dict]:
    """metrics.jsonl rows without the timing columns (which differ between runs)."""
    out = []
    for line in (Path(run_dir) / "metrics.jsonl").read_text().splitlines():
        row = json.loads(line)
        out.append({k: v for k, v in row.items() if k not in TIMING})
    return out


def final_arrays(run_dir: Path, step: int) -> dict[str, np.ndarray]:
    """Every array saved in checkpoint `step` of a run, by leaf name."""
    import jax

    from jaxuav import checkpoint

    mgr = checkpoint.manager(run_dir, 3)
    # Onto this process's first device, wherever the run kept them (several devices or hosts).
    here = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    target = {k: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=here)
              for k, m in checkpoint.read_array_metadata(mgr, step).items()}
    arrays = mgr.restore(step, args=checkpoint.ocp.args.Composite(
        state=checkpoint.ocp.args.StandardRestore(target))).state
    mgr.close()
    return {k: np.asarray(v) for k, v in arrays.items()}


def fresh_state(trainer, seed: int = 0):
    """trainer.init of one seed, compiled as training compiles it: one program (run eagerly,
    its hundreds of ops would each be compiled on their own, several seconds a process),
    through the program store (`stored`)."""
    import jax

    return stored(trainer, "init", _init, jax.random.key_data(jax.random.key(seed)))


def updates(trainer, state, num_updates: int):
    """(state, metrics stacked over updates) after `num_updates` updates of `trainer` from
    `state`, in one program through the program store (`stored`)."""
    return stored(trainer, f"run {num_updates}", functools.partial(_run, num_updates=num_updates),
                  state)


def train_in_one_program(config, seed: int = 0):
    """(final RunnerState, metrics stacked over updates) of one seed, trained in one call."""
    from jaxuav.mappo.trainer import Trainer

    trainer = Trainer(config)
    return updates(trainer, fresh_state(trainer, seed), config.num_updates)


def stored(trainer, name: str, fn, *args):
    """fn(trainer, *args) in one program, through the program store as a run's programs are
    (`jaxuav.host.compiled.compile_traced`): a later run of the suite reads it back instead
    of tracing and lowering it again (seconds a program). The trainer's env params are the
    program's inputs, as in a run. The key: the trainer's config (seed included), env and
    params types, `name` (what fn computes) and, beside jaxuav's, this file's source (fn is
    one of its functions)."""
    from jaxuav.host.compiled import program_identity, with_env_params
    from jaxuav.program_store import compile_program

    params = trainer.env_params
    identity = program_identity(trainer, ["tests", name, trainer.config.seed])
    program = compile_program(lambda p, *a: fn(with_env_params(trainer, p), *a), (params, *args),
                              identity if " at 0x" not in identity else None,
                              owners=(type(trainer), type(trainer.raw_env), Result))
    return program(params, *args)


_STORED_JITS: dict = {}  # this process's programs of `stored_jit`, by key


def stored_jit(fn, static_argnums: tuple[int, ...] = (), name: str = ""):
    """jax.jit(fn) for a test's own program, through the program store: a later run of the
    suite reads it back instead of tracing and lowering it (a second or more a program).

    Keyed on fn's place in its file (for a bound method, its object's repr, such as an env's),
    the repr of the static arguments, the types of the others, `name`, and the source of
    jaxuav, of this file and of fn's file (so its module constants are covered). A closure
    needs `name` to say what it closes over; a function whose key would hold an address
    (an object without a repr of its own) is compiled in the process only.

    `call.keys` holds the keys this wrapper was called with: a new one wherever jax.jit would
    trace again (other static arguments, tree structure, shapes or dtypes)."""
    import hashlib

    import jax

    from jaxuav.program_store import compile_program

    func = getattr(fn, "__func__", fn)
    code = func.__code__
    where = Path(code.co_filename)
    place = [where.name, hashlib.sha256(where.read_bytes()).hexdigest(), code.co_name,
             code.co_firstlineno, repr(getattr(fn, "__self__", None)), name]
    storable = " at 0x" not in repr(place) and (func.__closure__ is None or bool(name))
    # Programs of a key that does not say all fn traces (an unnamed closure) are this
    # wrapper's alone: another closure at the same place may close over other values.
    own: dict = {}
    keys: set = set()

    def call(*args):
        static = {i: args[i] for i in static_argnums}
        dynamic = [a for i, a in enumerate(args) if i not in static]
        leaves, tree = jax.tree.flatten(dynamic)
        key = repr([place, repr(static), str(tree), [str(jax.typeof(x)) for x in leaves]])
        keys.add(key)

        def traced(*values):
            it = iter(values)
            return fn(*[static[i] if i in static else next(it) for i in range(len(args))])

        identity = key if storable and " at 0x" not in key else None
        programs = _STORED_JITS if identity is not None else own
        if key not in programs:
            programs[key] = compile_program(traced, dynamic, identity, owners=(Result,))
        return programs[key](*dynamic)

    call.keys = keys
    return call


def _init(trainer, raw_key):
    import jax

    return trainer.init(jax.random.wrap_key_data(raw_key))


def _run(trainer, state, num_updates: int):
    return trainer.run(state, num_updates)


class Result:
    def __init__(self, code: int, out: str, err: str):
        self.returncode, self.stdout, self.stderr = code, out, err


@pytest.fixture
def cli(capsys):
    """cli("train", *args) runs `python -m jaxuav.train args` in this process (no re-import,
    compiled programs shared) and returns its exit code, stdout and stderr."""
    import importlib

    def call(module: str, *args: str) -> Result:
        main = importlib.import_module(f"jaxuav.{module}").main
        capsys.readouterr()
        code = main([str(a) for a in args])
        out, err = capsys.readouterr()
        return Result(code, out, err)

    return call


# Files by their measured time on one worker, longest first (test_experiments.py: minutes).
# pyproject's addopts keep this order (--no-loadscope-reorder; xdist's own puts the files
# with more tests first).
LONGEST_FIRST = ("test_experiments.py", "test_distributed.py", "test_learning.py",
                 "test_devices.py", "test_crash_consistency.py", "test_weights_learning.py",
                 "test_weights.py", "test_resume.py", "test_export.py", "test_jaxmarl.py",
                 "test_evaluate.py", "test_notebook.py", "test_train.py",
                 "test_uav_sensor_faults.py", "test_jax_release.py", "test_pso.py",
                 "test_program_store.py", "test_uav_intruders.py", "test_compile_cache.py",
                 "test_replay.py", "test_commands.py", "test_committed_records.py",
                 "test_uav_envelope.py")


def mend_compilation_cache(root: Path) -> list[str]:
    """Remove the halves of entries of XLA's persistent cache in `root` whose other half is
    missing (an entry `-cache` without its access time `-atime`, or the reverse), under JAX's
    lock; returns their names. A process killed between writing the two (a SIGKILL, a
    timeout) leaves such an entry, and from then on JAX's eviction fails on it, so every later
    write to the cache fails too (a warning per program) and each run compiles everything."""
    import filelock

    halves = {"-cache": "-atime", "-atime": "-cache"}
    removed = []
    with filelock.FileLock(root / ".lockfile", timeout=60):
        for path in sorted(root.iterdir()):
            suffix = path.name[-6:]
            if suffix in halves and not path.with_name(path.name[:-6] + halves[suffix]).exists():
                path.unlink(missing_ok=True)
                removed.append(path.name)
    return removed


def pytest_sessionstart(session):
    """Mend the suite's compilation cache before any worker compiles (where the suite caps
    it, which needs filelock, JAX evicts and can be stopped by a damaged entry)."""
    root = Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    if (not os.environ.get("PYTEST_XDIST_WORKER") and root.is_dir()
            and importlib.util.find_spec("filelock") is not None):
        mend_compilation_cache(root)


def pytest_collection_modifyitems(config, items):
    """The longest test files first (each file goes to one worker: --dist loadfile), so the
    workers finish together rather than one waiting while the other runs a long file last."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


# Outcomes of the xla_defaults tests run in a fresh interpreter, by node id, until reported.
_UNDER_DEFAULTS_OUTCOMES: dict[str, tuple[str, str]] = {}
REPORT_TO = "JAXUAV_TEST_REPORT_TO"  # the fresh interpreter writes its outcomes there


def pytest_pyfunc_call(pyfuncitem):
    """An `xla_defaults` test runs in a fresh interpreter (this one's flags are fixed at its
    first compile) under XLA's defaults, or the caller's flags: the first such test of a file
    runs all of them that this session runs, in one interpreter (`python -m pytest NODEIDS`),
    and each reports its own outcome there."""
    if pyfuncitem.get_closest_marker("xla_defaults") is None or os.environ.get(UNDER_DEFAULTS):
        return None
    if pyfuncitem.nodeid not in _UNDER_DEFAULTS_OUTCOMES:
        _UNDER_DEFAULTS_OUTCOMES.update(_under_defaults([
            item.nodeid for item in pyfuncitem.session.items
            if item.path == pyfuncitem.path and item.get_closest_marker("xla_defaults")
            and item.nodeid not in _UNDER_DEFAULTS_OUTCOMES]))
    outcome, text = _UNDER_DEFAULTS_OUTCOMES.pop(pyfuncitem.nodeid)
    if outcome == "skipped":
        pytest.skip(text)
    if outcome != "passed":
        pytest.fail(f"under XLA's default flags, in a fresh interpreter:\n{text}",
                    pytrace=False)
    return True


def _under_defaults(nodeids: list[str]) -> dict[str, tuple[str, str]]:
    """{node id: (outcome, text)} of `nodeids` run in one fresh interpreter under XLA's
    defaults (or the caller's flags). text: a failure's report, a skip's reason."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "outcomes.jsonl"
        env = {**os.environ, UNDER_DEFAULTS: "1", REPORT_TO: str(report),
               "XLA_FLAGS": USER_XLA_FLAGS or DEFAULT_FLAGS}
        done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-o", "addopts=",
                               "-p", "no:cacheprovider", *nodeids], cwd=ROOT, env=env,
                              capture_output=True, text=True)
        outcomes: dict[str, tuple[str, str]] = {}
        for line in (report.read_text().splitlines() if report.exists() else []):
            row = json.loads(line)
            if outcomes.get(row["nodeid"], ("passed",))[0] == "passed":  # the first not passed
                outcomes[row["nodeid"]] = (row["outcome"], row["text"])
    lost = (f"no outcome (the interpreter exited with code {done.returncode}):\n"
            f"{done.stdout[-6000:]}{done.stderr[-2000:]}")
    return {n: outcomes.get(n, ("failed", lost)) for n in nodeids}


def pytest_runtest_logreport(report):
    """In the fresh interpreter of the xla_defaults tests: each phase's outcome, for the
    process that started it (a failure with its report and captured output)."""
    path = os.environ.get(REPORT_TO)
    if not path or not os.environ.get(UNDER_DEFAULTS):
        return
    if report.skipped:
        text = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
    elif report.failed:
        text = "\n".join([report.longreprtext, *(f"{name}\n{body[-4000:]}"
                                                for name, body in report.sections)])
    else:
        text = ""
    with open(path, "a") as out:
        out.write(json.dumps({"nodeid": report.nodeid, "outcome": report.outcome,
                              "text": text[-8000:]}) + "\n")
