"""`jaxuav mission RUN --origin LAT,LON,ALT`: the paths a policy flies, as missions a ground
station loads.

    jaxuav mission RUN_DIR --origin 47.3977,8.5456,488 [--episodes 3] [--seed 1000]
                   [--spacing 10] [--turn 20] [--out DIR] [--firmware px4|ardupilot]

Flies the run's policy (mean action, through the safety filter unless the run's shield is
off) on `--episodes` evaluation scenarios of `--seed`, and writes into DIR (default
RUN_DIR/mission), per episode k and UAV i:
  episode_<k>_uav_<i>.waypoints  MAVLink waypoint file (QGC WPL 110, written and read back by
                                 pymavlink): home at the origin, then a speed change
                                 (MAV_CMD_DO_CHANGE_SPEED) before each waypoint whose leg is
                                 flown at another speed, and the waypoints (MAV_CMD_NAV_WAYPOINT,
                                 altitude relative to home);
  episode_<k>_uav_<i>.plan       the same mission as a QGroundControl plan (JSON), with the
                                 arena's obstacles as exclusion circles and the arena itself as
                                 an inclusion polygon in its geofence.
The arena's local frame (x east, y north, z up, metres from its corner) is placed with its
corner at the origin (latitude, longitude in degrees, altitude in m above the ellipsoid's
WGS84 datum, as pymap3d takes it) and converted with pymap3d (enu2geodetic / geodetic2enu).
Waypoints thin the flown path: a point is kept where the path has gone `--spacing` m since
the last kept one or turned more than `--turn` degrees from the last kept heading, and the
first and last points always; the speed of each leg is its length over the time flown.
Every file is written atomically; bad input (an origin out of range, a path outside the
arena, a missing dependency) is refused before anything is written.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np

from jaxuav import rundir
from jaxuav.commands import non_negative_int, positive_float, positive_int
from jaxuav.config import ConfigError
from jaxuav.policy import Policy, PolicyLoadError

INSTALL = "pip install 'jaxuav[mission]'"
NAV_WAYPOINT, CHANGE_SPEED = 16, 178  # MAV_CMD numbers
FRAME_GLOBAL, FRAME_RELATIVE_ALT = 0, 3  # MAV_FRAME numbers
FIRMWARE = {"px4": 12, "ardupilot": 3}  # MAV_AUTOPILOT numbers, as a .plan names them
QUADROTOR = 2  # MAV_TYPE
SPEED_STEP = 0.5  # m/s: a leg's speed is written when it differs from the last by more


def parse_origin(text: str) -> tuple[float, float, float]:
    """'LAT,LON,ALT' -> floats; ConfigError naming --origin for anything out of range."""
    try:
        lat, lon, alt = (float(x) for x in str(text).split(","))
    except ValueError:
        raise ConfigError([f"--origin: expected LAT,LON,ALT (degrees, degrees, m), e.g. "
                           f"47.3977,8.5456,488, got {text!r}"]) from None
    problems = []
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
        problems.append(f"--origin: latitude must be in [-90, 90] degrees, got {lat}")
    if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
        problems.append(f"--origin: longitude must be in [-180, 180] degrees, got {lon}")
    if not math.isfinite(alt):
        problems.append(f"--origin: altitude must be finite, got {alt}")
    if problems:
        raise ConfigError(problems)
    return lat, lon, alt


def thin(path: np.ndarray, spacing: float, turn_deg: float) -> np.ndarray:
    """Indices of the points of path (T, 3) m kept as waypoints: the first and the last, a
    point where the direction of flight has turned more than turn_deg from the one when the
    last point was kept (the corner), and a point `spacing` m in a straight line from the last
    kept one."""
    keep, heading = [0], None
    for t in range(1, len(path)):
        step = path[t] - path[t - 1]
        length = float(np.linalg.norm(step))
        if length < 1e-9:
            continue
        h = step / length
        if heading is None:
            heading = h
        elif t - 1 != keep[-1] and math.degrees(
                math.acos(float(np.clip(h @ heading, -1.0, 1.0)))) > turn_deg:
            keep.append(t - 1)
            heading = h
        if np.linalg.norm(path[t] - path[keep[-1]]) >= spacing:
            keep.append(t)
            heading = h
    if keep[-1] != len(path) - 1:
        keep.append(len(path) - 1)
    return np.asarray(keep)


def geodetic(points: np.ndarray, origin) -> np.ndarray:
    """(P, 3) local east, north, up m -> (P, 3) latitude, longitude (deg), altitude (m)."""
    import pymap3d

    lat, lon, alt = pymap3d.enu2geodetic(points[:, 0], points[:, 1], points[:, 2], *origin)
    return np.stack([lat, lon, alt], -1)


def local(points: np.ndarray, origin) -> np.ndarray:
    """The inverse of `geodetic`."""
    import pymap3d

    e, n, u = pymap3d.geodetic2enu(points[:, 0], points[:, 1], points[:, 2], *origin)
    return np.stack([e, n, u], -1)


def legs(path: np.ndarray, keep: np.ndarray, dt: float) -> np.ndarray:
    """(W - 1,) m/s: each leg's flown length over its flown time."""
    lengths = np.linalg.norm(np.diff(path, axis=0), axis=-1)
    return np.array([lengths[a:b].sum() / ((b - a) * dt) for a, b in zip(keep[:-1], keep[1:])])


def mission_items(wps: np.ndarray, speeds: np.ndarray, origin) -> list[dict]:
    """The mission (after home): per waypoint (lat, lon, alt above home) a speed change where
    the leg's speed changes by more than SPEED_STEP, then the waypoint."""
    items, last = [], None
    for k, (lat, lon, alt) in enumerate(wps):
        speed = speeds[k - 1] if k else (speeds[0] if len(speeds) else 0.0)
        if last is None or abs(speed - last) > SPEED_STEP:
            items.append({"command": CHANGE_SPEED, "frame": FRAME_RELATIVE_ALT,
                          "params": [1.0, round(float(speed), 2), -1.0, 0.0, 0.0, 0.0, 0.0]})
            last = speed
        items.append({"command": NAV_WAYPOINT, "frame": FRAME_RELATIVE_ALT,
                      "params": [0.0, 0.0, 0.0, 0.0, float(lat), float(lon),
                                 float(alt - origin[2])]})
    return items


def write_waypoints(path: Path, items: list[dict], origin) -> None:
    """The QGC WPL 110 file of the items, written by pymavlink's waypoint loader."""
    from pymavlink import mavwp
    from pymavlink.dialects.v20 import common as mavlink

    loader = mavwp.MAVWPLoader()
    home = [0.0, 0.0, 0.0, 0.0, origin[0], origin[1], origin[2]]
    for seq, item in enumerate([{"command": NAV_WAYPOINT, "frame": FRAME_GLOBAL,
                                 "params": home}] + items):
        loader.add(mavlink.MAVLink_mission_item_message(
            1, 1, seq, item["frame"], item["command"], int(seq == 0), 1, *item["params"]))
    with tempfile.TemporaryDirectory(dir=path.parent) as tmp:  # pymavlink writes by name
        loader.save(str(Path(tmp) / path.name))
        rundir.write_atomic(path, (Path(tmp) / path.name).read_text())


def read_waypoints(path: Path) -> list:
    """The mission items of a WPL file, as pymavlink's waypoint loader reads them."""
    from pymavlink import mavwp

    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    return [loader.wp(i) for i in range(loader.count())]


def plan(items: list[dict], origin, cruise: float, fence_circles: list, fence_polygon: list,
         firmware: str) -> dict:
    """A QGroundControl plan (its documented JSON structure, version 1)."""
    simple = [{"type": "SimpleItem", "autoContinue": True, "command": it["command"],
               "doJumpId": k + 1, "frame": it["frame"],
               "params": list(it["params"])}
              for k, it in enumerate(items)]
    for s in simple:
        if s["command"] == NAV_WAYPOINT:
            s["AMSLAltAboveTerrain"] = None
            s["Altitude"] = s["params"][6]
            s["AltitudeMode"] = 1  # relative to home
    return {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "mission": {"version": 2, "firmwareType": FIRMWARE[firmware],
                        "vehicleType": QUADROTOR, "cruiseSpeed": round(cruise, 2),
                        "hoverSpeed": round(cruise, 2),
                        "plannedHomePosition": [origin[0], origin[1], origin[2]],
                        "items": simple},
            "geoFence": {"version": 2,
                         "circles": [{"circle": {"center": [lat, lon], "radius": r},
                                      "inclusion": False, "version": 1}
                                     for lat, lon, r in fence_circles],
                         "polygons": [{"polygon": fence_polygon, "inclusion": True,
                                       "version": 1}]},
            "rallyPoints": {"version": 2, "points": []}}


PLAN_KEYS = {"fileType", "version", "groundStation", "mission", "geoFence", "rallyPoints"}


def plan_problems(data: dict) -> list[str]:
    """Where a .plan departs from QGroundControl's documented structure (empty: none)."""
    p = []
    if set(data) != PLAN_KEYS:
        p.append(f"top-level keys {sorted(data)} != {sorted(PLAN_KEYS)}")
        return p
    if data["fileType"] != "Plan" or data["version"] != 1:
        p.append("fileType must be 'Plan' and version 1")
    m = data["mission"]
    for key in ("version", "firmwareType", "vehicleType", "cruiseSpeed", "hoverSpeed",
                "plannedHomePosition", "items"):
        if key not in m:
            p.append(f"mission.{key} missing")
    if len(m.get("plannedHomePosition", [])) != 3:
        p.append("mission.plannedHomePosition must be [lat, lon, alt]")
    for k, item in enumerate(m.get("items", [])):
        if item.get("type") != "SimpleItem" or len(item.get("params", [])) != 7:
            p.append(f"mission.items[{k}]: a SimpleItem with 7 params")
        if item.get("doJumpId") != k + 1:
            p.append(f"mission.items[{k}].doJumpId must be {k + 1}")
    fence = data["geoFence"]
    if fence.get("version") != 2 or not {"circles", "polygons"} <= set(fence):
        p.append("geoFence: version 2 with circles and polygons")
    for c in fence.get("circles", []):
        if len(c["circle"]["center"]) != 2 or c["circle"]["radius"] <= 0:
            p.append("geoFence circle: center [lat, lon] and a radius > 0")
    for poly in fence.get("polygons", []):
        if len(poly["polygon"]) < 3:
            p.append("geoFence polygon: at least 3 vertices")
    return p


def write_missions(source, origin_text: str, out=None, episodes: int = 3, seed: int = 1000,
                   spacing: float = 10.0, turn: float = 20.0, firmware: str = "px4") -> list:
    """Fly and write the missions (see the module docstring); returns the files written."""
    origin = parse_origin(origin_text)
    if firmware not in FIRMWARE:
        raise ConfigError([f"--firmware: unknown {firmware!r}; allowed: {', '.join(FIRMWARE)}"])
    import importlib.util

    lacking = [m for m in ("pymap3d", "pymavlink") if importlib.util.find_spec(m) is None]
    if lacking:
        raise ConfigError([f"jaxuav mission needs {' and '.join(lacking)}: {INSTALL}"])
    policy = Policy.open(source)
    env, params = policy.env, policy.config.env_params()
    if not hasattr(params, "arena_size"):
        raise ConfigError([f"jaxuav mission: {policy.config.env.id} is not a UAV world "
                           f"(it has no arena to place)"])
    size, ceiling, dt = float(params.arena_size), float(params.ceiling), float(params.dt)
    flights = [policy.episode(env, params, jax.random.key(seed + k)) for k in range(episodes)]
    for k, (traj, _) in enumerate(flights):
        pos = np.asarray(traj["pos"], np.float64)
        if np.any(pos < -1e-6) or np.any(pos[..., :2] > size + 1e-6) or \
                np.any(pos[..., 2] > ceiling + 1e-6):
            raise ConfigError([f"jaxuav mission: episode {k} leaves the arena "
                               f"[0, {size:g}]^2 x [0, {ceiling:g}] m; nothing written"])
    out = Path(out) if out is not None else _default_out(Path(source))
    out.mkdir(parents=True, exist_ok=True)
    corners = np.array([[0, 0, 0], [size, 0, 0], [size, size, 0], [0, size, 0]], np.float64)
    polygon = [[float(a), float(b)] for a, b, _ in geodetic(corners, origin)]
    written = []
    for k, (traj, state) in enumerate(flights):
        cylinders = np.asarray(state.buildings)
        centres = geodetic(np.c_[cylinders[:, :2], np.zeros(len(cylinders))], origin)
        circles = [(float(c[0]), float(c[1]), float(r))
                   for c, r in zip(centres, cylinders[:, 2])]
        pos = np.asarray(traj["pos"], np.float64)
        for i in range(pos.shape[1]):
            path = _flown(pos[:, i], np.asarray(traj["arrived"])[:, i],
                          np.asarray(traj["crashed"])[:, i])
            keep = thin(path, spacing, turn)
            speeds = legs(path, keep, dt)
            items = mission_items(geodetic(path[keep], origin), speeds, origin)
            stem = out / f"episode_{k}_uav_{i}"
            write_waypoints(stem.with_suffix(".waypoints"), items, origin)
            cruise = float(np.max(speeds)) if len(speeds) else 0.0
            rundir.write_json(stem.with_suffix(".plan"),
                              plan(items, origin, cruise, circles, polygon, firmware))
            written += [stem.with_suffix(".waypoints"), stem.with_suffix(".plan")]
    return written


def _flown(pos: np.ndarray, arrived: np.ndarray, crashed: np.ndarray) -> np.ndarray:
    """A UAV's path up to the step it arrived or crashed (it stays put after)."""
    done = np.flatnonzero(arrived | crashed)
    return pos[: done[0] + 1] if len(done) else pos


def _default_out(source: Path) -> Path:
    base = source.parent if source.is_file() else source
    return base / "mission"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="jaxuav mission", description=__doc__.split("\n")[0])
    ap.add_argument("run_dir", help="a run directory or a saved policy file")
    ap.add_argument("--origin", required=True, metavar="LAT,LON,ALT",
                    help="where the arena's corner (x = y = z = 0) lies")
    ap.add_argument("--episodes", type=positive_int, default=3)
    ap.add_argument("--seed", type=non_negative_int, default=1000)
    ap.add_argument("--spacing", type=positive_float, default=10.0,
                    help="m flown between kept waypoints at most")
    ap.add_argument("--turn", type=positive_float, default=20.0,
                    help="degrees of turn that keep a waypoint")
    ap.add_argument("--firmware", default="px4", help=f"{', '.join(FIRMWARE)}")
    ap.add_argument("--out", help="output folder (default RUN_DIR/mission)")
    args = ap.parse_args(argv)
    try:
        files = write_missions(args.run_dir, args.origin, args.out, args.episodes, args.seed,
                               args.spacing, args.turn, args.firmware)
    except (ConfigError, PolicyLoadError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {len(files)} files ({len(files) // 2} missions) to {files[0].parent}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
