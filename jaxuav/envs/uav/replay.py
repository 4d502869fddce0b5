"""An interactive 3D replay of evaluated episodes: one self-contained HTML page (plotly).

`write_replay_html` takes the (traj, final_state) pairs returned by
`jaxuav.evaluation.rollout_episode`, like `jaxuav.envs.uav.viewer.plot_episode`, and writes a page that
opens offline (plotly.js is embedded): a dropdown picks the episode, a slider (or Play) moves
every UAV's marker along its path step by step. plotly is imported inside the functions, so the
package imports without it.
"""

from __future__ import annotations

from html import escape
from pathlib import Path

import numpy as np

from jaxuav.envs.uav.types import EnvParams, EnvState
from jaxuav.envs.uav.viewer import OVERFLY_ROOM

CYLINDER_SIDES = 24  # facets of an obstacle's mesh
RING_POINTS = 30  # points of a target's arrival-radius circle
FRAME_MS = 60  # ms per step when playing

# Marker symbol of a UAV at a step, by its state then (arrived / crashed / flying).
STATE_SYMBOL = {"arrived": "circle-open", "crashed": "x", "flying": "circle"}
# End-state markers: legend text, colour, size, symbol.
END_STYLE = {"arrived": ("arrived", "green", 9, "circle-open"),
             "crashed": ("crashed", "red", 7, "x"),
             "flying": ("still flying", "darkorange", 7, "square-open")}


def _palette(n: int) -> list[str]:
    from plotly.colors import qualitative

    colours = qualitative.Plotly
    return [colours[i % len(colours)] for i in range(n)]


def _states(arrived: np.ndarray, crashed: np.ndarray) -> np.ndarray:
    """(..., N) str: "arrived", "crashed" or "flying" from (..., N) bool flags."""
    return np.where(arrived, "arrived", np.where(crashed, "crashed", "flying"))


def _first_step(flags: np.ndarray) -> np.ndarray:
    """(N,) int: the first step at which each column of flags (T + 1, N) is True (-1 if never)."""
    return np.where(flags.any(axis=0), flags.argmax(axis=0), -1)


def _arena_box(size: float, ceiling: float):
    """The arena's 12 edges as one line trace (None separates the edges)."""
    import plotly.graph_objects as go

    corners = [(0.0, 0.0), (size, 0.0), (size, size), (0.0, size), (0.0, 0.0)]
    xs, ys, zs = [], [], []
    for z in (0.0, ceiling):  # bottom and top rectangles
        xs += [c[0] for c in corners] + [None]
        ys += [c[1] for c in corners] + [None]
        zs += [z] * len(corners) + [None]
    for x, y in corners[:4]:  # vertical edges
        xs += [x, x, None]
        ys += [y, y, None]
        zs += [0.0, ceiling, None]
    return go.Scatter3d(x=xs, y=ys, z=zs, mode="lines", name="arena", hoverinfo="skip",
                        line=dict(color="gray", width=2))


def _obstacle_mesh(obstacles: np.ndarray, ceiling: float):
    """All cylinders (M, 4), M > 0, as one mesh: side and top cap, up to the ceiling at most.

    Tan: top at least OVERFLY_ROOM m below the ceiling (can be overflown), grey: taller.
    Hovering shows each obstacle's radius and real height in m.
    """
    import plotly.graph_objects as go

    k = CYLINDER_SIDES
    theta = 2.0 * np.pi * np.arange(k) / k
    xs, ys, zs, faces, colours, text = [], [], [], [], [], []
    for j, (x, y, r, h) in enumerate(obstacles):
        top = min(h, ceiling)
        base = j * (2 * k + 1)  # vertices: k on the ground, k on top, the top centre
        xs += [*(x + r * np.cos(theta))] * 2 + [x]
        ys += [*(y + r * np.sin(theta))] * 2 + [y]
        zs += [0.0] * k + [top] * k + [top]
        for s in range(k):
            a, b = base + s, base + (s + 1) % k
            faces += [(a, b, b + k), (a, b + k, a + k), (a + k, b + k, base + 2 * k)]
        colour = "tan" if h <= ceiling - OVERFLY_ROOM else "darkgray"
        colours += [colour] * 3 * k
        text += [f"obstacle {j}: radius {r:.1f} m, height {h:.1f} m"] * (2 * k + 1)
    i, jj, kk = np.array(faces).T
    return go.Mesh3d(x=xs, y=ys, z=zs, i=i, j=jj, k=kk, facecolor=colours, opacity=0.55,
                     hovertext=text, hoverinfo="text", showlegend=True,
                     name=f"obstacles (tan: top >= {OVERFLY_ROOM:g} m below the ceiling,"
                          " grey: taller)")


def _coverage_mesh(covered: np.ndarray, size: float):
    """The covered cells of the (G, G) map, some covered, as green squares on the ground."""
    import plotly.graph_objects as go

    g = covered.shape[0]
    edges = np.linspace(0.0, size, g + 1)
    vx, vy = np.meshgrid(edges, edges, indexing="ij")  # vertex (i, j) has index i * (g + 1) + j
    ci, cj = np.nonzero(covered)
    v = ci * (g + 1) + cj
    i = np.concatenate([v, v])
    j = np.concatenate([v + g + 1, v + g + 2])
    k = np.concatenate([v + g + 2, v + 1])
    return go.Mesh3d(x=vx.ravel(), y=vy.ravel(), z=np.zeros(vx.size), i=i, j=j, k=k,
                     color="green", opacity=0.3, hoverinfo="skip", showlegend=True,
                     name=f"covered ground ({covered.mean():.0%})")


def _cursor(pos: np.ndarray, state: np.ndarray, t: int, colours: list[str]):
    """Every UAV's marker at step t: pos (N, 3) m, state (N,) str."""
    import plotly.graph_objects as go

    return go.Scatter3d(
        x=pos[:, 0], y=pos[:, 1], z=pos[:, 2], mode="markers",
        name="UAVs at the slider's step",
        marker=dict(size=6, color=colours, symbol=[STATE_SYMBOL[s] for s in state]),
        hovertext=[f"UAV {i}, step {t}: {s}" for i, s in enumerate(state)], hoverinfo="text")


def _episode_traces(traj: dict, state: EnvState, params: EnvParams, visible: bool) -> list:
    """The traces of one episode, its UAV cursor last (the trace the animation frames move)."""
    import plotly.graph_objects as go

    pos = np.asarray(traj["pos"], np.float32)
    n = pos.shape[1]
    size, ceiling = float(params.arena_size), float(params.ceiling)
    radius = float(params.arrival_radius)
    target = np.asarray(state.target)
    colours = _palette(n)
    steps = np.arange(pos.shape[0])
    phi = np.linspace(0.0, 2.0 * np.pi, RING_POINTS)

    covered, obstacles = np.asarray(state.covered), np.asarray(state.buildings)
    # plotly.js fails on a mesh without faces: leave out what there is none of.
    traces = ([_coverage_mesh(covered, size)] if covered.any() else []) + (
        [_obstacle_mesh(obstacles, ceiling)] if len(obstacles) else [])
    if "obstacles" in traj:  # intruders: their tracks on the ground, and a mesh where they end
        moving = np.asarray(traj["obstacles"])[:, len(obstacles):]
        for j in range(moving.shape[1]):
            traces.append(go.Scatter3d(
                x=moving[:, j, 0], y=moving[:, j, 1], z=np.zeros(len(moving)), customdata=steps,
                mode="lines", name=f"intruder {j} (its track; radius {moving[0, j, 2]:.1f} m)",
                line=dict(color="firebrick", width=3, dash="dot"),
                hovertemplate=f"intruder {j}, step %{{customdata}}<extra></extra>"))
    for i, colour in enumerate(colours):
        traces.append(go.Scatter3d(
            x=pos[:, i, 0], y=pos[:, i, 1], z=pos[:, i, 2], customdata=steps, mode="lines",
            name=f"UAV {i}", legendgroup=f"uav{i}", line=dict(color=colour, width=4),
            hovertemplate=f"UAV {i}, step %{{customdata}}<br>"
                          "x %{x:.1f} m, y %{y:.1f} m, z %{z:.1f} m<extra></extra>"))
        traces.append(go.Scatter3d(
            x=target[i, 0] + radius * np.cos(phi), y=target[i, 1] + radius * np.sin(phi),
            z=np.full_like(phi, target[i, 2]), mode="lines", legendgroup=f"uav{i}",
            showlegend=False, hoverinfo="skip", line=dict(color=colour, width=2, dash="dash")))
    traces.append(go.Scatter3d(
        x=pos[0, :, 0], y=pos[0, :, 1], z=pos[0, :, 2], mode="markers", name="start",
        marker=dict(size=4, color=colours, symbol="square"),
        hovertext=[f"UAV {i} start" for i in range(n)], hoverinfo="text"))
    traces.append(go.Scatter3d(
        x=target[:, 0], y=target[:, 1], z=target[:, 2], mode="markers",
        name=f"target (dashed: {radius:g} m arrival radius)",
        marker=dict(size=6, color=colours, symbol="diamond", line=dict(color="black", width=1)),
        hovertext=[f"UAV {i} target" for i in range(n)], hoverinfo="text"))

    # End state: the final state's flags, each with the step at which it was reached.
    end = _states(np.asarray(state.arrived), np.asarray(state.crashed))
    when = {"arrived": _first_step(np.asarray(traj["arrived"])),
            "crashed": _first_step(np.asarray(traj["crashed"])),
            "flying": np.full(n, len(pos) - 1)}
    for name, (legend, colour, marker_size, symbol) in END_STYLE.items():
        idx = np.flatnonzero(end == name)
        traces.append(go.Scatter3d(
            x=pos[-1, idx, 0], y=pos[-1, idx, 1], z=pos[-1, idx, 2], mode="markers",
            name=f"{legend} ({len(idx)}/{n})",
            marker=dict(size=marker_size, color=colour, symbol=symbol),
            hovertext=[f"UAV {i} {legend} at step {when[name][i]}" for i in idx],
            hoverinfo="text"))
    first = _states(np.asarray(traj["arrived"][0]), np.asarray(traj["crashed"][0]))
    traces.append(_cursor(pos[0], first, 0, colours))
    for trace in traces:
        trace.visible = visible
    return traces


def _summary(traj: dict, state: EnvState, params: EnvParams, label: str) -> str:
    steps = len(traj["pos"]) - 1
    n = len(state.arrived)
    return (f"{label}: {int(np.sum(state.arrived))}/{n} arrived, {int(np.sum(state.crashed))} "
            f"crashed, {steps} steps ({steps * float(params.dt):g} s), "
            f"coverage {np.mean(state.covered):.0%}")


def replay_figure(episodes: list[tuple[dict, EnvState, str]], params: EnvParams,
                  title: str = "Episode replay"):
    """The plotly Figure of write_replay_html (see there), for notebooks and tests.

    Trace 0 is the arena box (always shown), then each episode's traces in turn, each episode's
    UAV markers (moved by the slider) last; only the first episode's traces are visible until
    the dropdown picks another.
    """
    import plotly.graph_objects as go

    if not episodes:
        raise ValueError("no episodes to replay")
    size, ceiling, dt = float(params.arena_size), float(params.ceiling), float(params.dt)
    data = [_arena_box(size, ceiling)]
    spans, titles = [], []  # spans: each episode's (first, last) trace index
    for e, (traj, state, label) in enumerate(episodes):
        first = len(data)
        data += _episode_traces(traj, state, params, visible=e == 0)
        spans.append((first, len(data) - 1))
        titles.append(f"{title} | {_summary(traj, state, params, label)}")
    cursors = [end for _, end in spans]

    # One frame per step up to the longest episode; a shorter episode's UAVs rest at their end.
    longest = max(len(traj["pos"]) - 1 for traj, _, _ in episodes)
    frames = []
    for t in range(longest + 1):
        moved = []
        for traj, _, _ in episodes:
            s = min(t, len(traj["pos"]) - 1)
            pos = np.asarray(traj["pos"][s], np.float32)
            moved.append(_cursor(pos, _states(traj["arrived"][s], traj["crashed"][s]), s,
                                 _palette(len(pos))))
        frames.append(go.Frame(name=str(t), data=moved, traces=cursors))

    still = {"frame": {"duration": 0, "redraw": True}, "mode": "immediate",
             "transition": {"duration": 0}}
    slider = dict(
        active=0, x=0.08, len=0.9, y=0.02, pad=dict(t=10),
        currentvalue=dict(prefix="step ", font=dict(size=13, color="#444")),
        font=dict(color="rgba(0,0,0,0)"),  # a label per step would overlap; currentvalue shows it
        steps=[dict(method="animate", label=f"{t} ({t * dt:g} s)", args=[[str(t)], still])
               for t in range(longest + 1)])
    play = dict(
        type="buttons", direction="left", x=0.0, y=0.02, xanchor="left", yanchor="top",
        pad=dict(t=10), showactive=False,
        buttons=[dict(label="Play", method="animate",
                      args=[None, {"frame": {"duration": FRAME_MS, "redraw": True},
                                   "fromcurrent": True, "transition": {"duration": 0}}]),
                 dict(label="Pause", method="animate", args=[[None], still])])
    menus = [play]
    if len(episodes) > 1:
        buttons = []
        for (_, _, label), (first, end), text in zip(episodes, spans, titles):
            visible = [i == 0 or first <= i <= end for i in range(len(data))]
            buttons.append(dict(label=label, method="update",
                                args=[{"visible": visible}, {"title.text": text}]))
        menus.append(dict(type="dropdown", buttons=buttons, x=0.0, y=1.0, xanchor="left",
                          yanchor="top", active=0))

    axis = dict(showbackground=False, zeroline=False)
    layout = go.Layout(
        title=dict(text=titles[0], x=0.5, font=dict(size=14)),
        scene=dict(xaxis=dict(axis, range=[0, size], title="x (m)"),
                   yaxis=dict(axis, range=[0, size], title="y (m)"),
                   zaxis=dict(axis, range=[0, ceiling], title="z (m)"),
                   # True proportions in metres: the arena is wider than it is high.
                   aspectmode="manual", aspectratio=dict(x=1, y=1, z=ceiling / size),
                   camera=dict(eye=dict(x=-0.9, y=-1.5, z=0.8))),
        legend=dict(x=1.0, y=0.95, xanchor="right", bgcolor="rgba(255,255,255,0.7)"),
        margin=dict(l=0, r=0, t=50, b=60),
        updatemenus=menus, sliders=[slider])
    return go.Figure(data=data, layout=layout, frames=frames)


def write_replay_html(episodes: list[tuple[dict, EnvState, str]], params: EnvParams,
                      path: str | Path, title: str = "Episode replay") -> Path:
    """Write an interactive 3D replay of episodes to path (one self-contained HTML page).

    episodes: (traj, final_state, label) per episode, traj and final_state as returned by
    `jaxuav.evaluation.rollout_episode`: traj["pos"] (T + 1, N, 3) m, traj["arrived"],
    traj["crashed"] (T + 1, N) bool; final_state.target (N, 3) m, .obstacles (M, 4) centre x,
    centre y, radius, height in m, .covered (G, G) bool, .arrived, .crashed (N,) bool. Episodes
    may differ in length T; all share params (arena_size, ceiling m; dt s; arrival_radius m).

    The page shows one episode at a time (a dropdown picks it, labelled by `label`): the arena
    box, the obstacles as cylinders (tan: can be overflown, grey: taller; cut at the ceiling),
    the covered ground cells, each UAV's path (one colour per UAV) with its start (square), its
    target (diamond) and arrival radius (dashed), and its end state: arrived (green ring),
    crashed (red x) or still flying (orange square). The slider and Play move a marker per UAV
    along its path (ring once arrived, x once crashed). Axes are in metres at true proportions.
    plotly.js is embedded, so the page (about 5 MB) opens without network access.
    Returns the path.
    """
    fig = replay_figure(episodes, params, title)
    html = fig.to_html(include_plotlyjs=True, full_html=True, auto_play=False,
                       div_id="replay", config={"displaylogo": False, "responsive": True})
    html = html.replace("<head>", f"<head><title>{escape(title)}</title>", 1)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(html, encoding="utf-8")
    return path
