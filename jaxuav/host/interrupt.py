"""Signals during training: the first SIGINT/SIGTERM finishes the current chunk and saves, a
second one exits at once (the last checkpoint stays intact)."""

from __future__ import annotations

import signal
import sys


class Interrupt:
    """Context manager; `requested` turns true at the first signal."""

    def __init__(self):
        self.requested = False
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:
            for sig, old in self._old.items():
                signal.signal(sig, old)
            raise KeyboardInterrupt
        self.requested = True
        print(f"\n{signal.Signals(signum).name}: finishing the current chunk, then saving "
              f"(press Ctrl-C again to quit at once; the last checkpoint stays intact)",
              file=sys.stderr, flush=True)

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
