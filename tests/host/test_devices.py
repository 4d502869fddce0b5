"""Training laid over several devices (config `devices`): in a subprocess that sees 4 forced
host devices, the same seeds give the same run on 1, 2 or 4 devices (to float tolerance: the
reductions over envs are summed in another order), a checkpoint saved on one count resumes on
another, and a count the envs or the machine cannot take is refused by name."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HARNESS = Path(__file__).with_name("sharded_runs.py")
TOLERANCE = {"arrays": 1e-3, "metrics": 1e-4}


def in_four_devices(out: Path, *args: str) -> dict:
    """What the harness found in a process that sees 4 forced host devices."""
    flags = " ".join([os.environ.get("XLA_FLAGS", ""),
                      "--xla_force_host_platform_device_count=4"])
    done = subprocess.run([sys.executable, str(HARNESS), str(out), *args], capture_output=True,
                          text=True, env={**os.environ, "XLA_FLAGS": flags}, timeout=900)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    return json.loads((out / "found.json").read_text())


@pytest.fixture(scope="module")
def found(tmp_path_factory):  # minutes: the tests that use it are marked slow
    return in_four_devices(tmp_path_factory.mktemp("devices"))


def close(gap: dict) -> bool:
    return gap["same_keys"] and all(gap[k] <= tol for k, tol in TOLERANCE.items())


@pytest.mark.slow
def test_sharded_training_equals_one_device(found):
    assert found["devices"] == 4
    assert close(found["four_vs_one"]), found["four_vs_one"]
    assert close(found["vmapped_seeds"]), found["vmapped_seeds"]


@pytest.mark.slow
def test_a_checkpoint_resumes_on_another_device_count(found):
    for case in ("4_then_1", "1_then_2"):
        assert close(found[case]), (case, found[case])
    # The new placement is the run's from then on.
    assert found["4_then_1_config"] == 1 and found["1_then_2_config"] == 2


def test_device_counts_that_cannot_work_are_refused_by_name(tmp_path):
    found = in_four_devices(tmp_path, "--refusals")
    assert found["devices"] == 4
    assert "devices: 3 does not divide num_envs=4" in found["refused_divisor"]
    assert "devices: 8 asked, but this process sees 4 cpu device(s)" in found["refused_count"]
    assert found["auto"] == 4  # "auto": every device the process sees
