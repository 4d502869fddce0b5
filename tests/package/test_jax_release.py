"""The installed JAX compiles jaxuav's programs right at large batches, and a known-bad release
is named at import.

jax/jaxlib 0.10.2 returns wrong numbers on CPU under jit for a vmapped matrix-vector product
followed by a reduction, from 32,769 rows of float32 (upstream jax issue 39103). These tests
fail on such a release. In a process that sees 8 forced host devices, `release_guard.py`
computes three things two ways each: upstream's pattern (jit against eager), one env step
(8,200 envs x 4 UAVs in one call against 8 calls of 1,025) and one training update (on one
device against its envs split over 8 devices). Each pair must agree to float rounding. The
process compiles with the suite's flags (tests/conftest.py), which halve its time; on 0.10.2
the reproducer fails under them as under XLA's defaults (benchmarks/RESULTS.md).
"""

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from jaxuav import jax_release

HARNESS = Path(__file__).with_name("release_guard.py")


@pytest.fixture(scope="module")
def found(tmp_path_factory):
    out = tmp_path_factory.mktemp("release")
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=8"
    env = {**os.environ, "XLA_FLAGS": flags}
    done = subprocess.run([sys.executable, str(HARNESS), str(out)], capture_output=True,
                          text=True, env=env, timeout=900)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    return json.loads((out / "found.json").read_text())


@pytest.mark.slow
def test_vmapped_matrix_vector_product_then_sum_is_compiled_right(found):
    """Upstream's reproducer: jit against eager at 32,769 rows (0.10.2: the last row's
    1073741824 comes out as 1071645696)."""
    got = found["reproducer"]
    assert got["last_jit"] == got["last_eager"] == float((got["rows"] - 1) ** 2), (
        f"jax {found['jax']} miscompiles a vmapped matvec + sum: {got}")
    assert got["float"] <= 1e-6, got


def assert_agree(found: dict, check: str, tolerance: float, what: str) -> None:
    """The check ran above the breaking size and its two computations agree: integer and
    boolean entries equal, floats within `tolerance` (relative to max(1, |value|))."""
    got = found[check]
    assert got["rows"] > 32_768
    assert got["unequal"] == 0 and got["float"] <= tolerance, (
        f"jax {found['jax']}: {what}: {got}")


@pytest.mark.slow
def test_env_step_of_8200_envs_equals_it_in_pieces(found):
    assert_agree(found, "env_step", 1e-5,
                 "one step of 8,200 envs differs from the same envs stepped in pieces")


@pytest.mark.slow
def test_training_update_of_8200_envs_equals_it_split_over_8_devices(found):
    assert_agree(found, "training_update", 1e-4, "one update of 8,200 envs differs from "
                 "the same update with its envs split over 8 devices")


def test_a_known_bad_release_is_named_at_import_with_the_fix():
    with pytest.warns(jax_release.KnownBadJaxWarning) as caught:
        found = jax_release.warn_if_known_bad({"jax": "0.10.2", "jaxlib": "0.10.2"})
    assert len(found) == 1 and len(caught) == 1  # one warning, both packages named in it
    message = str(caught[0].message)
    assert "jax 0.10.2" in message and "jaxlib 0.10.2" in message and "39103" in message
    assert "!=0.10.2" in message  # the fix, as a pip command
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a good release warns nothing
        assert jax_release.warn_if_known_bad({"jax": "0.10.1", "jaxlib": "0.10.1"}) == []


def test_this_environment_has_no_known_bad_release():
    """What pyproject.toml resolves to must not be a release the package warns about."""
    assert jax_release.problems(jax_release.installed_versions()) == []
