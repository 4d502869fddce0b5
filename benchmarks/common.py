"""What every benchmark script shares: the machine description and the JSON output."""

from __future__ import annotations

import json
import os
import platform

import jax


def machine() -> dict:
    return {"platform": platform.platform(), "processor": platform.processor(),
            "cpu_count": os.cpu_count(), "jax": jax.__version__,
            "device": str(jax.devices()[0])}


def write_results(path: str, payload: dict) -> None:
    """Write {"machine": ..., **payload} as JSON to path, creating its folder."""
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with open(path, "w") as f:
        json.dump({"machine": machine(), **payload}, f, indent=2)
    print(f"wrote {path}")


def default_out(script: str, name: str) -> str:
    return os.path.join(os.path.dirname(os.path.abspath(script)), "results", name)
