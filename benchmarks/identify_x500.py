"""The X500's numbers for the envelope world (UAV-x500-v0), read from crazyflow's model: its
thrust over mass, and the response time of its achieved acceleration to a step in the commanded
one, fitted from a flight in crazyflow (the extra jaxuav[crazyflow]).

    python benchmarks/identify_x500.py [--dynamics so_rpy] [--out FILE]

The flight: hovering, then a reference with a step in acceleration (a m/s^2 along x, so the
set-points are p0 + a t^2 / 2, v0 + a t, feed-forward a), tracked by crazyflow's Mellinger
controller; the achieved acceleration is the finite difference of the vehicle's velocity at
100 Hz. The response rises to the command in about 0.3 s, then overshoots (by about half,
at 0.65 s) while the position loop catches up with the reference, and settles. Fitted over the
rise (until the achieved acceleration first reaches the command): a(t) = a_c (1 - exp(-(t - d)
/ tau)) for t > d, least squares over tau and the dead time d: the envelope world's
first-order lag. The overshoot is not modelled there (its vehicle lags and never catches up,
so it is the more pessimistic of the two); the peak is reported.
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np

import jaxuav  # noqa: F401  (sets crazyflow's scipy mode before scipy is imported)
from common import default_out, machine


def flight(dynamics: str, accel: float, seconds: float = 3.0):
    """(t s, achieved acceleration along x m/s^2) at 100 Hz of an X500 given a step of
    `accel` m/s^2 at t = 0 from hover."""
    import crazyflow as cf
    from crazyflow.sim.functional import state_control

    sim = cf.Sim(n_worlds=1, n_drones=1, drone=cf.Drone.hb_x500,
                 dynamics=cf.Dynamics(dynamics), control=cf.Control.state, freq=500,
                 state_freq=100, attitude_freq=500)
    data = sim.data
    data = data.replace(states=data.states.replace(pos=data.states.pos.at[..., 2].set(10.0)))
    p0 = np.array([0.0, 0.0, 10.0])
    a = np.array([accel, 0.0, 0.0])
    yaw = np.array([0, 0, 0, 1.0, 0, 0, 0])

    def tick(d, k):
        t = k / 100.0
        on = (t > 0).astype(jnp.float32)
        cmd = jnp.concatenate([p0 + 0.5 * a * on * t * t, a * on * t, a * on, yaw])
        d = sim._step(state_control(d, cmd[None, None]), 5)
        return d, d.states.vel[0, 0, 0]

    hover = 200  # 2 s of hover first, to settle
    ks = jnp.arange(-hover, int(seconds * 100))
    _, vx = jax.jit(lambda d: jax.lax.scan(tick, d, ks))(data)
    vx = np.asarray(vx)[hover - 1:]
    t = (np.arange(len(vx) - 1) + 0.5) / 100.0
    return t, np.diff(vx) * 100.0


def fit(t: np.ndarray, acc: np.ndarray, target: float) -> dict:
    """Least-squares tau and dead time of a(t) = target (1 - exp(-(t - d) / tau)) over the
    rise, and the overshoot's peak."""
    rise = int(np.argmax(acc >= target)) or len(acc)
    peak = float(acc.max()) / target
    t, acc = t[:rise], acc[:rise]
    best = None
    for d in np.arange(0.0, 0.3, 0.005):
        for tau in np.arange(0.02, 1.5, 0.005):
            model = target * (1 - np.exp(-np.clip(t - d, 0, None) / tau))
            err = float(np.mean((model - acc) ** 2))
            if best is None or err < best[0]:
                best = (err, tau, d)
    return {"tau_s": best[1], "dead_time_s": best[2], "rms_error_mps2": best[0] ** 0.5,
            "rise_s": float(t[-1]) if len(t) else 0.0, "peak_over_command": peak}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dynamics", default="so_rpy")
    ap.add_argument("--accel", type=float, nargs="+", default=[1.0, 2.0, 4.0])
    ap.add_argument("--out", default=default_out(__file__, "identify_x500.json"))
    args = ap.parse_args()
    from crazyflow.dynamics import load_params

    import crazyflow as cf

    model = load_params(cf.Dynamics(args.dynamics), cf.Drone.hb_x500)
    mass, thrust_max, thrust_min = (float(model[k]) for k in ("mass", "thrust_max",
                                                               "thrust_min"))
    rows = []
    print(f"{'step m/s^2':>10} {'tau s':>7} {'dead s':>7} {'rms':>6} {'rise s':>7} "
          f"{'peak':>6}")
    for accel in args.accel:
        t, acc = flight(args.dynamics, accel)
        row = {"accel_mps2": accel, **fit(t, acc, accel)}
        rows.append(row)
        print(f"{accel:>10.1f} {row['tau_s']:>7.3f} {row['dead_time_s']:>7.3f} "
              f"{row['rms_error_mps2']:>6.3f} {row['rise_s']:>7.3f} "
              f"{row['peak_over_command']:>6.0%}")
    out = {"machine": machine(), "vehicle": "hb_x500", "dynamics": args.dynamics,
           "mass_kg": mass, "thrust_max_per_motor_N": thrust_max,
           "thrust_min_per_motor_N": thrust_min,
           "thrust_accel_mps2": 4 * thrust_max / mass,
           "min_thrust_accel_mps2": 4 * thrust_min / mass, "steps": rows}
    print(f"thrust / mass {out['thrust_accel_mps2']:.2f} m/s^2, min "
          f"{out['min_thrust_accel_mps2']:.2f} m/s^2 (mass {mass} kg)")
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
