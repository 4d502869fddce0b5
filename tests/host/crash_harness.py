"""`python -m jaxuav.train` that SIGKILLs itself at a chosen moment, for the crash tests.

    python tests/crash_harness.py POINT N DELAY -- <jaxuav.train arguments>
    python tests/crash_harness.py --serve

`--serve` imports jaxuav once and then forks one such run per request, so a chain of kills does
not spend most of its time importing (see `serve`). The fork is safe: importing jaxuav starts
no thread and no XLA backend, so every child begins as a fresh interpreter would.

POINT names what is under way when the process dies, N which occurrence (1 = the first),
DELAY seconds after it began (a kill from a timer thread, so it lands inside the work):

    compile   building a compiled chunk (Chunk.__init__)
    chunk     running a compiled chunk (Chunk.__call__)
    save      writing a checkpoint (checkpoint.save), DELAY into it
    saved     just after a checkpoint save returned (before the next chunk)
    metrics   appending a chunk's rows to metrics.jsonl: half the text written, then killed
    rewrite   rewriting config.json / a trimmed metrics.jsonl / summary.json: the temporary
              file half written, then killed
    finish    writing the final summary and learning curve (after the last checkpoint)

The patching lives here, not in the package: production code has no fault hooks.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import traceback


def die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def nth_call(owner, name: str, n: int, before=None, after=None) -> None:
    """Wrap owner.name so that its n-th call runs `before(args)` first / `after()` after."""
    original = getattr(owner, name)
    count = [0]

    def wrapper(*args, **kwargs):
        count[0] += 1
        hit = count[0] == n
        if hit and before is not None:
            before(*args, **kwargs)
        out = original(*args, **kwargs)
        if hit and after is not None:
            after()
        return out

    setattr(owner, name, wrapper)


def die_in(delay: float):
    def start(*_args, **_kwargs):
        timer = threading.Timer(delay, die)
        timer.daemon = True
        timer.start()
    return start


def install(point: str, n: int, delay: float) -> None:
    from jaxuav import checkpoint, rundir
    from jaxuav.host import report
    from jaxuav.host import session as runner

    if point in ("compile", "chunk"):
        nth_call(runner.Chunk, "__init__" if point == "compile" else "__call__", n,
                 before=die_in(delay))
    elif point == "save":
        nth_call(checkpoint, "save", n, before=die_in(delay))
    elif point == "saved":
        nth_call(checkpoint, "save", n, after=die)
    elif point == "finish":
        nth_call(report, "finish", n, before=die_in(delay))
    elif point == "metrics":
        def torn_append(log, rows):
            text = "".join(__import__("json").dumps(r) + "\n" for r in rows)
            log._file.write(text[: len(text) // 2])
            log._file.flush()
            os.fsync(log._file.fileno())
            die()
        nth_call(rundir.MetricsLog, "append", n, before=torn_append)
    elif point == "rewrite":
        def torn_rewrite(path, text):
            tmp = path.with_name(f".{path.name}.tmp")
            tmp.write_text(text[: len(text) // 2])
            die()
        nth_call(rundir, "write_atomic", n, before=torn_rewrite)
    else:
        raise SystemExit(f"unknown kill point {point!r}")


def run(point: str, n: int, delay: float, train_args: list[str]) -> int:
    install(point, n, delay)
    import jax

    # A process that dies at a chosen moment reads compiled programs but writes none: killed
    # inside a write, it would leave the persistent cache an entry without its access time.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1e9)
    from jaxuav.train import main

    return main(train_args)


def serve() -> None:
    """One request per stdin line, JSON {point, n, delay, args, stdout, stderr}: fork a child
    that writes its output to the files named and runs `run`; answer with one stdout line,
    JSON {"returncode": ...}, negative for a signal as `subprocess` reports it."""
    import jaxuav.train  # noqa: F401  (what every child shares)

    for line in sys.stdin:
        req = json.loads(line)
        # What makes the fork safe: a thread (or an XLA backend's pool) would not survive it.
        assert threading.active_count() == 1, "crash_harness --serve: a thread before fork"
        pid = os.fork()
        if pid == 0:  # the child: its own output files, then the run
            for fd, path in ((1, req["stdout"]), (2, req["stderr"])):
                os.dup2(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC), fd)
            code = 1
            try:
                code = run(req["point"], req["n"], req["delay"], req["args"])
            except SystemExit as done:
                code = done.code if isinstance(done.code, int) else 1
            except BaseException:
                traceback.print_exc()
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(code)
        _, status = os.waitpid(pid, 0)
        code = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
        print(json.dumps({"returncode": code}), flush=True)


if __name__ == "__main__":
    if sys.argv[1:] == ["--serve"]:
        serve()
        sys.exit(0)
    point, n, delay, sep, *train_args = sys.argv[1:]
    assert sep == "--", "usage: crash_harness.py POINT N DELAY -- ARGS"
    sys.exit(run(point, int(n), float(delay), train_args))
