"""Pictures of one episode: a 3D view and a top view with the coverage map (matplotlib, headless).

`plot_episode` takes the trajectory and final state returned by
`jaxuav.baselines.rollout_episode`, so any policy's episode can be drawn the same way.
"""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from jaxuav.envs.uav.types import EnvParams, EnvState  # noqa: E402


def _colours(n: int) -> list:
    cmap = plt.get_cmap("tab10" if n <= 10 else "turbo")
    return [cmap(i if n <= 10 else i / max(n - 1, 1)) for i in range(n)]


OVERFLY_ROOM = 5.0  # m between an obstacle's top and the ceiling for it to count as low


def _obstacle_style(height: float, ceiling: float) -> tuple[str, float]:
    """Colour and alpha of a cylinder: tan if a UAV can pass OVERFLY_ROOM m over it, else grey."""
    return ("tan", 0.45) if height <= ceiling - OVERFLY_ROOM else ("dimgray", 0.25)


def _draw_cylinder(ax, x: float, y: float, r: float, h: float, colour: str, alpha: float):
    theta = np.linspace(0.0, 2.0 * np.pi, 40)
    zs = np.array([0.0, h])
    t, zz = np.meshgrid(theta, zs)
    ax.plot_surface(x + r * np.cos(t), y + r * np.sin(t), zz, color=colour, alpha=alpha,
                    linewidth=0, shade=True)
    ax.plot(x + r * np.cos(theta), y + r * np.sin(theta), np.full_like(theta, h), color=colour,
            lw=0.8)


def _draw_intruders(ax3, top, cylinders: np.ndarray, first: int, ceiling: float) -> None:
    """The intruders' tracks (dotted, on the ground) and their cylinders at the end (red), on
    the top view and (where given) the 3D axes; cylinders (T + 1, M + I, 4), the intruders
    from index `first`."""
    for j in range(first, cylinders.shape[1]):
        x, y, r, h = cylinders[-1, j]
        track = cylinders[:, j, :2]
        top.plot(track[:, 0], track[:, 1], color="firebrick", lw=1.0, ls=":")
        top.add_patch(Circle((x, y), r, facecolor="firebrick", edgecolor="black", alpha=0.5,
                             lw=0.8))
        if ax3 is not None:
            ax3.plot(track[:, 0], track[:, 1], np.zeros(len(track)), color="firebrick",
                     lw=1.0, ls=":")
            _draw_cylinder(ax3, x, y, r, min(h, ceiling), "firebrick", 0.25)


def _draw_top(top, traj: dict, state: EnvState, params: EnvParams, ax3=None) -> None:
    """The top view of one episode on the axes `top`: covered cells shaded, obstacles as
    circles with their heights in m, intruders (also on ax3 where given) with their tracks,
    each UAV's path, start (o), target (*) with the arrival radius, and crash (x)."""
    pos = np.asarray(traj["pos"])
    obstacles = np.asarray(state.buildings)
    covered = np.asarray(state.covered)
    target, crashed = np.asarray(state.target), np.asarray(state.crashed)
    size, ceiling = float(params.arena_size), float(params.ceiling)
    radius = float(params.arrival_radius)
    cell = size / covered.shape[0]
    top.imshow(covered.T, origin="lower", extent=(0, size, 0, size), cmap="Greens", vmin=0,
               vmax=2.5, interpolation="nearest")
    for x, y, r, h in obstacles:
        colour, _ = _obstacle_style(h, ceiling)
        top.add_patch(Circle((x, y), r, facecolor=colour, edgecolor="black", alpha=0.6, lw=0.8))
        top.annotate(f"{h:.0f}", (x, y), ha="center", va="center", fontsize=7)
    if "obstacles" in traj:  # intruders: their tracks, and where they were at the end
        _draw_intruders(ax3, top, np.asarray(traj["obstacles"]), len(obstacles), ceiling)
    for i, colour in enumerate(_colours(pos.shape[1])):
        p = pos[:, i]
        top.plot(p[:, 0], p[:, 1], color=colour, lw=1.6, label=f"UAV {i}")
        top.scatter(*p[0, :2], color=colour, marker="o", s=30, zorder=3)
        top.scatter(*target[i, :2], color=colour, marker="*", s=140, edgecolor="black", zorder=3)
        top.add_patch(Circle(target[i, :2], radius, fill=False, edgecolor=colour, ls="--"))
        if crashed[i]:
            top.scatter(*p[-1, :2], color="red", marker="x", s=120, linewidths=3, zorder=4)
    top.set(xlim=(0, size), ylim=(0, size), xlabel="x (m)", ylabel="y (m)", aspect="equal")
    top.set_xticks(np.arange(0, size + 1, 5 * cell))
    top.set_yticks(np.arange(0, size + 1, 5 * cell))
    top.legend(loc="upper left", fontsize=7, ncol=2, framealpha=0.8)


def plot_side_by_side(episodes: list, params: EnvParams, path: str | Path,
                      title: str = "") -> Path:
    """Top views of recorded episodes [(traj, final state, label)] of one scenario in one row
    (e.g. one policy at contrasting reward weights), each titled with its label and what its
    UAVs did (arrived, crashed, coverage, time); saved to path (PNG)."""
    fig, axes = plt.subplots(1, len(episodes), figsize=(5.5 * len(episodes), 5.8),
                             squeeze=False)
    for top, (traj, state, label) in zip(axes[0], episodes):
        _draw_top(top, traj, state, params)
        top.set_title(f"{label}\n{int(np.sum(state.arrived))}/{len(state.arrived)} arrived, "
                      f"{int(np.sum(state.crashed))} crashed, coverage "
                      f"{np.mean(state.covered):.0%}, {len(traj['pos']) - 1} steps",
                      fontsize=9)
    fig.suptitle(title)
    return _save(fig, path, dpi=100)


def plot_episode(traj: dict, state: EnvState, params: EnvParams, path: str | Path,
                 title: str = "") -> Path:
    """Save a two-panel figure of one episode to path (PNG); returns the path.

    traj: "pos" (T + 1, N, 3) m, "crashed" (T + 1, N) bool (as from rollout_episode);
    state: the final EnvState (targets, obstacles (M, 4), covered (G, G), arrived, crashed).
    Left: 3D trajectories, starts (o), targets (*) with the arrival radius, cylinders (tan: low
    enough to overfly, grey: taller, drawn up to the ceiling), crashes (x). Right: top view with the
    covered cells shaded, obstacles as circles (with their height in m) and the same paths.
    With traj["obstacles"] (a world with intruders) the intruders are drawn red where they
    ended, with their tracks dotted.
    """
    pos = np.asarray(traj["pos"])
    crashed = np.asarray(state.crashed)
    arrived = np.asarray(state.arrived)
    target = np.asarray(state.target)
    obstacles = np.asarray(state.buildings)
    covered = np.asarray(state.covered)
    size, ceiling = float(params.arena_size), float(params.ceiling)
    radius = float(params.arrival_radius)
    colours = _colours(pos.shape[1])

    fig = plt.figure(figsize=(15, 6.5))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    top = fig.add_subplot(1, 2, 2)

    for x, y, r, h in obstacles:
        colour, alpha = _obstacle_style(h, ceiling)
        _draw_cylinder(ax3, x, y, r, min(h, ceiling), colour, alpha)
    _draw_top(top, traj, state, params, ax3)
    phi = np.linspace(0.0, 2.0 * np.pi, 30)
    for i, colour in enumerate(colours):
        p = pos[:, i]
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], color=colour, lw=1.6)
        ax3.scatter(*p[0], color=colour, marker="o", s=30, depthshade=False)
        ax3.scatter(*target[i], color=colour, marker="*", s=120, edgecolor="black",
                    depthshade=False)
        ax3.plot(target[i, 0] + radius * np.cos(phi), target[i, 1] + radius * np.sin(phi),
                 np.full_like(phi, target[i, 2]), color=colour, lw=0.8, ls="--")
        if crashed[i]:
            ax3.scatter(*p[-1], color="red", marker="x", s=120, linewidths=3, depthshade=False)

    ax3.set(xlim=(0, size), ylim=(0, size), zlim=(0, ceiling), xlabel="x (m)", ylabel="y (m)",
            zlabel="z (m)")
    ax3.set_box_aspect((1, 1, 0.45))
    ax3.view_init(elev=28, azim=-115)
    ax3.set_title("3D trajectories (o start, * target, x crash)\n"
                  f"tan: obstacle top >= {OVERFLY_ROOM:g} m below the ceiling (can be overflown),"
                  " grey: taller")
    top.set_title(f"top view: covered cells (green) {covered.mean():.0%}, "
                  f"obstacle heights in m")
    fig.suptitle(title or f"{int(arrived.sum())}/{len(arrived)} arrived, "
                 f"{int(crashed.sum())} crashed, {pos.shape[0] - 1} steps")
    return _save(fig, path, dpi=110)


def _save(fig, path: str | Path, dpi: int) -> Path:
    """Lay out, write (PNG, its folder made) and close a figure; returns the path."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def animate_episode(traj: dict, state: EnvState, params: EnvParams, path: str | Path,
                    every: int = 2, trail: int = 8, fps: int = 10, dpi: int = 60) -> Path:
    """Save a GIF of one episode seen from above to path; returns the path.

    traj and state as for plot_episode. Each frame (every `every`-th step, plus the last) shows
    the obstacles (circles), the targets (*) with their arrival radius, every UAV at its current
    position with a trail of its last `trail` frames, arrived UAVs ringed in green and crashed
    ones marked x in red, and the intruders (red) where they are at that step; the title
    gives the step and the coverage so far.
    """
    from matplotlib.animation import FuncAnimation, PillowWriter

    pos = np.asarray(traj["pos"])
    arrived = np.asarray(traj["arrived"])
    crashed = np.asarray(traj["crashed"])
    coverage = np.asarray(traj["coverage"])
    target = np.asarray(state.target)
    obstacles = np.asarray(state.buildings)
    moving = np.asarray(traj["obstacles"])[:, len(obstacles):] if "obstacles" in traj else None
    size, ceiling = float(params.arena_size), float(params.ceiling)
    radius = float(params.arrival_radius)
    steps = pos.shape[0] - 1
    n = pos.shape[1]
    colours = _colours(n)
    frames = list(range(0, steps + 1, max(every, 1)))
    if frames[-1] != steps:
        frames.append(steps)

    fig, ax = plt.subplots(figsize=(5, 5))
    for x, y, r, h in obstacles:
        colour, _ = _obstacle_style(h, ceiling)
        ax.add_patch(Circle((x, y), r, facecolor=colour, edgecolor="black", alpha=0.6, lw=0.8))
    for i, colour in enumerate(colours):
        ax.scatter(*target[i, :2], color=colour, marker="*", s=140, edgecolor="black", zorder=3)
        ax.add_patch(Circle(target[i, :2], radius, fill=False, edgecolor=colour, ls="--"))
    intruders = [] if moving is None else [
        ax.add_patch(Circle(tuple(c[:2]), c[2], facecolor="firebrick", edgecolor="black",
                            alpha=0.5, lw=0.8)) for c in moving[0]]
    trails = [ax.plot([], [], color=c, lw=1.5, alpha=0.7)[0] for c in colours]
    dots = ax.scatter(pos[0, :, 0], pos[0, :, 1], c=colours, s=40, zorder=4, edgecolor="black")
    rings = ax.scatter([], [], facecolor="none", edgecolor="green", s=160, lw=2, zorder=5)
    crosses = ax.scatter([], [], color="red", marker="x", s=120, linewidths=3, zorder=6)
    ax.set(xlim=(0, size), ylim=(0, size), xlabel="x (m)", ylabel="y (m)", aspect="equal")
    title = ax.set_title("")
    fig.tight_layout()

    def draw(t: int):
        first = max(0, frames.index(t) - trail) if t in frames else 0
        start = frames[first]
        for i, line in enumerate(trails):
            line.set_data(pos[start:t + 1, i, 0], pos[start:t + 1, i, 1])
        dots.set_offsets(pos[t, :, :2])
        for j, patch in enumerate(intruders):
            patch.set_center(tuple(moving[t, j, :2]))
        done_a, done_c = arrived[t], crashed[t]
        rings.set_offsets(pos[t, done_a, :2] if done_a.any() else np.empty((0, 2)))
        crosses.set_offsets(pos[t, done_c, :2] if done_c.any() else np.empty((0, 2)))
        cov = float(coverage[t - 1]) if t > 0 and len(coverage) else 0.0
        title.set_text(f"step {t}/{steps}  coverage {cov:.0%}  "
                       f"arrived {int(done_a.sum())}/{n}  crashed {int(done_c.sum())}")
        return [*trails, *intruders, dots, rings, crosses, title]

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(path, writer=PillowWriter(fps=fps), dpi=dpi)
    plt.close(fig)
    return path


def draw_episodes(episodes: list, env, params: EnvParams, out: Path, label: str) -> None:
    """The UAV world's viewer (`EnvSpec.viewer`): for recorded episodes [(traj, final state,
    title)], trajectories*.png, episode_0.gif, waypoints/episode_*.csv and replay.html (all of
    them in one interactive 3D page) in the folder `out`."""
    from jaxuav.envs.uav.replay import write_replay_html

    out = Path(out)
    (out / "waypoints").mkdir(parents=True, exist_ok=True)
    titled = []
    for k, (traj, state, name) in enumerate(episodes):
        arrived, crashed = int(np.sum(state.arrived)), int(np.sum(state.crashed))
        title = (f"{name}: {arrived}/{env.num_agents} arrived, {crashed} crashed, coverage "
                 f"{float(np.mean(state.covered)):.0%}")
        plot_episode(traj, state, params, out / ("trajectories.png" if k == 0
                                                 else f"trajectories_{k}.png"), title=title)
        write_waypoints(traj, params, out / "waypoints" / f"episode_{k}.csv")
        if k == 0:
            animate_episode(traj, state, params, out / "episode_0.gif")
        titled.append((traj, state, f"episode {k}"))
    write_replay_html(titled, params, out / "replay.html", title=label)


def write_waypoints(traj: dict, params: EnvParams, path: Path) -> None:
    """One row per UAV and time step: t (s), uav, x, y, z (m), vx, vy, vz (m/s), status."""
    pos = np.asarray(traj["pos"])
    dt = float(params.dt)
    vel = np.concatenate([np.diff(pos, axis=0) / dt, np.zeros((1,) + pos.shape[1:])], 0)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "uav", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "status"])
        for t in range(pos.shape[0]):
            for i in range(pos.shape[1]):
                status = ("crashed" if traj["crashed"][t, i] else
                          "arrived" if traj["arrived"][t, i] else "flying")
                w.writerow([f"{t * dt:.2f}", i, *(f"{v:.3f}" for v in pos[t, i]),
                            *(f"{v:.3f}" for v in vel[t, i]), status])
