"""The package's shape: public names, one version, shipped configs, the `jaxuav` command, and
imports that go one way (the library never loads the host layer)."""

import os
import subprocess
import sys

import pytest

import jaxuav
from jaxuav import cli
from jaxuav.config import Config, from_dict, load, shipped_configs

HOST_LAYER = ("jaxuav.host", "jaxuav.train", "jaxuav.evaluate", "jaxuav.cli", "jaxuav.demo",
              "jaxuav.experiments")


def test_library_modules_never_import_the_host_layer():
    code = ("import sys, jaxuav.env, jaxuav.registry, jaxuav.mappo.trainer, jaxuav.policy, "
            "jaxuav.evaluation, jaxuav.baselines, jaxuav.checkpoint, jaxuav.envs.uav.replay; "
            f"print([m for m in {HOST_LAYER!r} if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"


def test_the_commands_never_import_an_optional_simulator_until_asked():
    """crazyflow (with MuJoCo) takes seconds to import: only `--sim crazyflow` loads it."""
    code = ("import sys, jaxuav.evaluate, jaxuav.train, jaxuav.experiments.__main__; "
            "print([m for m in ('crazyflow', 'mujoco') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"


def test_public_names_resolve_and_version_is_single_sourced():
    from importlib.metadata import version

    import importlib

    for name, (module, attribute) in jaxuav._EXPORTS.items():  # each is its module's own
        assert getattr(jaxuav, name) is getattr(importlib.import_module(module), attribute)
    assert set(jaxuav.__all__) == {"__version__", *jaxuav._EXPORTS}
    assert version("jaxuav") == jaxuav.__version__
    env, params = jaxuav.make("UAV-8-v0")
    assert env.num_agents == 8 and isinstance(env, jaxuav.MultiAgentEnv)


def test_shipped_configs_load_by_name_and_scenarios_set_defaults():
    assert {"default", "paper", "smoke"} <= set(shipped_configs())
    assert load("paper").ent_coef == 0.1
    windy = load(None, ["env.id=UAV-windy-v0", "env.wind_std=0.5"])
    assert windy.env_params().wind_std == 0.5  # the key overrides the scenario's 1.0
    assert windy.env_params().wind_mean.tolist() == pytest.approx([0.3, 0.0, 0.0])
    assert jaxuav.make_env(load(None, ["env.id=UAV-8-v0"])).num_agents == 8
    # A config saved before env ids (env.scenario and every shape key) is the same config.
    old = {"scenario": "UAV-8-v0", "num_uavs": 8, "num_obstacles": 8, "params": {}}
    assert from_dict({**Config().to_dict(), "env": old}) == load(None, ["env.id=UAV-8-v0"])


def test_jaxuav_command_dispatches(capsys):
    assert cli.main(["--help"]) == 0 and "evaluate" in capsys.readouterr().out
    assert cli.main(["fly"]) == 2
    assert cli.main(["train", "--config", "smoke", "lrr=1"]) == 2
    assert "lrr: unknown key" in capsys.readouterr().err


@pytest.mark.parametrize("extra,name", [("pettingzoo", "to_pettingzoo"),
                                        ("jaxmarl", "from_jaxmarl")])
def test_adapters_import_without_their_optional_extra(extra, name):
    code = (f"import sys; sys.modules[{extra!r}] = None\n"  # makes `import {extra}` fail
            "import jaxuav.adapters\n"
            "try:\n"
            f"    jaxuav.adapters.{name}\n"
            "except ImportError as err:\n"
            "    print(err)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert f"jaxuav[{extra}]" in out.stdout


@pytest.mark.xla_defaults
def test_tests_that_judge_learning_run_under_xla_defaults():
    """The suite compiles for compile time; a test judging what a run learns gets
    a fresh interpreter with the flags the product runs with (conftest.pytest_pyfunc_call)."""
    from conftest import DEFAULT_FLAGS, USER_XLA_FLAGS

    assert os.environ["XLA_FLAGS"] == (USER_XLA_FLAGS or DEFAULT_FLAGS)
