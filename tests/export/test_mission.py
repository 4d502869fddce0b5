"""Mission files of flown paths: the MAVLink WPL file reads back with pymavlink's loader and
the QGroundControl plan has the documented structure, both returning the path within the
stated tolerance; thinning keeps turns and ends; bad input is refused with nothing written.
Needs the mission extra (skipped without it; CI runs it with the deploy extra)."""

import importlib.util
import json
import re
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(
    not all(importlib.util.find_spec(m) for m in ("pymap3d", "pymavlink")),
    reason="the mission extra (pymap3d, pymavlink) is not installed")

from jaxuav.config import ConfigError  # noqa: E402
from jaxuav.mission import (CHANGE_SPEED, NAV_WAYPOINT, local, main, parse_origin,  # noqa: E402
                            plan_problems, read_waypoints, thin)

ROOT = Path(__file__).resolve().parents[2]
POLICY = ROOT / "benchmarks" / "results" / "experiments" / "cells" / "base-s0"
ORIGIN = "47.397742,8.545594,488.0"  # the PX4 SITL default home
TOLERANCE_M = 0.2  # lat/lon are written with 6 decimals (0.11 m); altitudes to 1 mm


@pytest.fixture(scope="module")
def missions(tmp_path_factory):
    out = tmp_path_factory.mktemp("mission")
    assert main([str(POLICY), "--origin", ORIGIN, "--episodes", "2", "--out", str(out)]) == 0
    return out


def test_every_uav_of_every_episode_gets_both_files(missions):
    names = sorted(p.name for p in missions.iterdir())
    assert names == sorted(f"episode_{k}_uav_{i}.{ext}" for k in range(2) for i in range(4)
                           for ext in ("waypoints", "plan"))


def test_the_waypoint_file_reads_back_with_pymavlink_and_returns_the_path(missions):
    from jaxuav.mission import _flown, geodetic

    items = read_waypoints(missions / "episode_0_uav_0.waypoints")
    assert items[0].seq == 0 and items[0].current == 1 and items[0].frame == 0  # home
    origin = parse_origin(ORIGIN)
    assert abs(items[0].x - origin[0]) < 1e-6 and abs(items[0].y - origin[1]) < 1e-6
    wps = [w for w in items[1:] if w.command == NAV_WAYPOINT]
    assert any(w.command == CHANGE_SPEED and w.param2 > 0 for w in items[1:])
    back = local(np.array([[w.x, w.y, w.z + origin[2]] for w in wps]), origin)
    # The same flight again, natively: the kept points of its path.
    from jaxuav.policy import Policy
    import jax

    policy = Policy.open(POLICY)
    traj, _ = policy.episode(policy.env, policy.config.env_params(), jax.random.key(1000))
    path = _flown(np.asarray(traj["pos"], np.float64)[:, 0], np.asarray(traj["arrived"])[:, 0],
                  np.asarray(traj["crashed"])[:, 0])
    kept = path[thin(path, 10.0, 20.0)]
    assert back.shape == kept.shape
    assert float(np.max(np.abs(back - kept))) < TOLERANCE_M
    assert np.allclose(geodetic(kept, origin)[:, 2] - origin[2], [w.z for w in wps], atol=1e-3)


def test_the_plan_has_the_documented_structure_and_the_same_mission(missions):
    data = json.loads((missions / "episode_0_uav_0.plan").read_text())
    assert plan_problems(data) == []
    items = read_waypoints(missions / "episode_0_uav_0.waypoints")[1:]
    simple = data["mission"]["items"]
    assert [s["command"] for s in simple] == [w.command for w in items]
    for s, w in zip(simple, items):
        assert np.allclose(s["params"][4:], [w.x, w.y, w.z], atol=1e-6)
    fence = data["geoFence"]
    assert len(fence["circles"]) == 8 and not any(c["inclusion"] for c in fence["circles"])
    assert len(fence["polygons"][0]["polygon"]) == 4 and fence["polygons"][0]["inclusion"]
    assert plan_problems({**data, "mission": {**data["mission"], "items": [{}]}})


def test_thinning_keeps_the_ends_and_the_turns():
    leg = np.linspace([0, 0, 10], [50, 0, 10], 26)  # 2 m steps east, then north
    path = np.concatenate([leg, leg[-1] + np.linspace([0, 2, 0], [0, 50, 0], 25)])
    keep = thin(path, spacing=1000.0, turn_deg=20.0)
    assert keep[0] == 0 and keep[-1] == len(path) - 1
    assert 25 in keep or 26 in keep  # the corner
    assert len(thin(path, 10.0, 20.0)) == pytest.approx(1 + 100 / 10, abs=2)


def test_bad_origins_and_options_are_refused_before_anything_is_written(tmp_path, capsys):
    for bad, says in [("91,8,0", "latitude must be in [-90, 90]"),
                      ("47,181,0", "longitude must be in [-180, 180]"),
                      ("47,8", "expected LAT,LON,ALT"), ("47,8,nan", "altitude must be finite")]:
        with pytest.raises(ConfigError, match=re.escape(says)):
            parse_origin(bad)
        assert main([str(POLICY), "--origin", bad, "--out", str(tmp_path / "m")]) == 2
    assert main([str(POLICY), "--origin", ORIGIN, "--firmware", "betaflight",
                 "--out", str(tmp_path / "m")]) == 2
    assert "--firmware: unknown 'betaflight'" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()
