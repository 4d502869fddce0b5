"""`python -m jaxuav.train` that SIGKILLs itself at a chosen moment, for the crash tests.

    python tests/crash_harness.py POINT N DELAY -- <jaxuav.train arguments>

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

import os
import signal
import sys
import threading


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
    from jaxuav import checkpoint, rundir, runner

    if point in ("compile", "chunk"):
        nth_call(runner.Chunk, "__init__" if point == "compile" else "__call__", n,
                 before=die_in(delay))
    elif point == "save":
        nth_call(checkpoint, "save", n, before=die_in(delay))
    elif point == "saved":
        nth_call(checkpoint, "save", n, after=die)
    elif point == "finish":
        nth_call(runner, "_finish", n, before=die_in(delay))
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


if __name__ == "__main__":
    point, n, delay, sep, *train_args = sys.argv[1:]
    assert sep == "--", "usage: crash_harness.py POINT N DELAY -- ARGS"
    install(point, int(n), float(delay))
    from jaxuav.train import main

    sys.exit(main(train_args))
