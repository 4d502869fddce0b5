"""What every benchmark script shares: the machine description and the JSON output."""

from __future__ import annotations

import json
import os
import platform

import jax


def cpu() -> dict:
    """The CPU's model name and widest x86 vector extension: compile and run times differ by
    up to 2x between the AVX-512 and the AVX2-only hosts this project's figures come from."""
    try:
        info = open("/proc/cpuinfo").read()
    except OSError:
        return {"cpu": platform.processor(), "simd": None}
    model = next((line.split(":", 1)[1].strip() for line in info.splitlines()
                  if line.startswith("model name")), platform.processor())
    flags = set(next((line.split(":", 1)[1].split() for line in info.splitlines()
                      if line.startswith("flags")), []))
    simd = next((f for f in ("avx512f", "avx2", "avx") if f in flags), None)
    return {"cpu": model, "simd": simd}


def machine() -> dict:
    """Where the figures come from; XLA_FLAGS too, since a flag such as
    --xla_cpu_max_isa=AVX2 changes the code XLA emits for this CPU."""
    return {"platform": platform.platform(), "processor": platform.processor(), **cpu(),
            "cpu_count": os.cpu_count(), "jax": jax.__version__,
            "device": str(jax.devices()[0]), "xla_flags": os.environ.get("XLA_FLAGS", "")}


def compile_and_time(jitted, args: tuple, repeats: int) -> tuple[float, float]:
    """(compile s, best run s of `repeats`) of jax.jit-ed `jitted` at `args`, after one warm-up
    run (first runs pay allocation and thread start)."""
    import time

    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t0)
    return compile_s, best


def write_results(path: str, payload: dict) -> None:
    """Write {"machine": ..., **payload} as JSON to path, creating its folder."""
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with open(path, "w") as f:
        json.dump({"machine": machine(), **payload}, f, indent=2)
    print(f"wrote {path}")


def default_out(script: str, name: str) -> str:
    return os.path.join(os.path.dirname(os.path.abspath(script)), "results", name)
