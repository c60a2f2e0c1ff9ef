"""The 3D flight viewer: a plotly 3D scene with one animation frame per displayed instant.

Each frame shows the body, the four arms (arm 1, along x_B, in red), each rotor disc tilted at its
*actual* α_i, its thrust vector ``kp Ω_i²`` along the rotor axis, and the path flown so far, over a
ground grid; the reference path is drawn dotted when recorded. A pose flight adds its reference
pose as a translucent ghost vehicle; a flight through actuator faults draws a stopped rotor grey,
without thrust. The page's script (``report.js``)
adds play/pause, a time slider and a playback-speed selector that drive ``Plotly.animate``;
plotly's own camera controls rotate and zoom.
"""

from __future__ import annotations

import math

import numpy as np
import plotly.graph_objects as go

from ..params import VehicleParams
from ..state import SPIN_SIGNS
from ._load import Run
from .figures import FONT
from .geometry import BOX_TRIANGLES, ROTOR_RADIUS, frame_indices, vehicle_pose

__all__ = ["ViewerData", "viewer_figure", "MAX_FRAMES"]

MAX_FRAMES = 200
N_RIM = 16
#: The moving traces, in order (then, for a pose flight, "ghost body", "ghost arms and rims").
DYNAMIC = ("path", "arm 1", "arms 2-4", "body", "discs", "rims", "thrust", "tips")
_ARM1, _ARM, _THRUST = "#d62728", "#333333", "#ff7f0e"
_CCW, _CW = "rgba(214,39,40,0.45)", "rgba(31,119,180,0.45)"
#: A stopped rotor's disc, a frozen servo's disc, the ghost of the reference pose.
_STOPPED, _STUCK, _GHOST = "rgba(127,127,127,0.85)", "rgba(148,103,189,0.6)", "#2ca02c"


def typed(a) -> np.ndarray:
    """A float32 array for a frame: the page's payload stores it compactly and plotly.js reads it
    as a typed array (:mod:`._pack`)."""
    return np.ascontiguousarray(a, dtype="<f4")


def _f32(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float32)


#: Farthest position drawn, m: beyond it a flight has diverged (and the scene's grid would overflow).
DRAWN_M = 1e6


def _drawable(pos: np.ndarray) -> np.ndarray:
    """Which positions (N, 3) are finite and within :data:`DRAWN_M` of the origin (N,)."""
    return np.all(np.abs(pos) <= DRAWN_M, axis=1)


def _nice_step(extent: float) -> float:
    raw = max(extent, 1e-9) / 8.0
    p = 10.0 ** math.floor(math.log10(raw))  # a float: the grid is NaN-separated
    return next(m * p for m in (1, 2, 5, 10) if m * p >= raw)


def _aspect(*ranges) -> dict:
    """Aspect ratio giving the three axes equal scales (the largest axis is 1)."""
    ext = [r[1] - r[0] for r in ranges]
    m = max(ext)
    return dict(x=ext[0] / m, y=ext[1] / m, z=ext[2] / m)


def _segments(starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Points start, end, NaN for each segment: (S, 3), (S, 3) -> (3 S, 3)."""
    nan = np.full_like(starts, np.nan)
    return np.stack([starts, ends, nan], axis=1).reshape(-1, 3)


def _loops(rims: np.ndarray) -> np.ndarray:
    """Closed rims (R, K, 3) -> one polyline with NaN separators ((K + 1) R, 3)."""
    nan = np.full((rims.shape[0], 1, 3), np.nan)
    return np.concatenate([rims, nan], axis=1).reshape(-1, 3)


def _disc_triangles(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangle fans for 4 discs whose vertices are [hub, rim_0..rim_{k-1}] each (k + 1 per disc)."""
    i, j, l = [], [], []
    for r in range(4):
        base = r * (k + 1)
        for s in range(k):
            i.append(base)
            j.append(base + 1 + s)
            l.append(base + 1 + (s + 1) % k)
    return np.array(i), np.array(j), np.array(l)


class ViewerData:
    """The viewer's figure (first frame), its animation frames (plotly frame dicts), the frames'
    times (s), the vehicle magnification, the thrust drawing scale (m/N) and a readout line per
    frame (tilts, thrusts, attitude, position)."""

    def __init__(self, figure: go.Figure, frames: list[dict], times: np.ndarray, scale: float, thrust_scale: float,
                 info: list[str] | None = None):
        self.info = info or [""] * len(times)
        self.figure = figure
        self.frames = frames
        self.times = times
        self.scale = scale
        self.thrust_scale = thrust_scale


def _scene_box(pts: np.ndarray, pose, span: float, scale: float
               ) -> tuple[list[float], list[float], list[float], np.ndarray]:
    """Fixed axes with equal scales (aspectmode "data"), each axis spanning what is drawn along it
    (at least two vehicle spans: ``span`` m, drawn ``scale`` times larger), and the ground grid at the bottom.

    ``pts`` (N, 3) are the finite path points (m) and ``pose`` the vehicle drawn at the frames.
    Returns the x, y, z ranges ([lo, hi], m) and the grid as NaN-separated segments (M, 3).
    """
    allpts = np.concatenate([pts, pose.tips.reshape(-1, 3), pose.discs.reshape(-1, 3)])
    allpts = allpts[np.all(np.isfinite(allpts), axis=1)]
    lo, hi = allpts.min(axis=0), allpts.max(axis=0)
    margin = 0.3 * span * scale
    mid = 0.5 * (lo + hi)
    half = np.maximum(0.5 * (hi - lo) + margin, span * scale)
    zg = float(lo[2] - margin)
    xr = [float(mid[0] - half[0]), float(mid[0] + half[0])]
    yr = [float(mid[1] - half[1]), float(mid[1] + half[1])]
    # The floor sits a little below the grid so the grid is not hidden in it.
    zr = [zg - 0.1 * margin, float(max(hi[2] + margin, zg + 2 * half[2]))]
    step = _nice_step(max(xr[1] - xr[0], yr[1] - yr[0]))
    gx = np.arange(math.ceil(xr[0] / step), math.floor(xr[1] / step) + 1) * step
    gy = np.arange(math.ceil(yr[0] / step), math.floor(yr[1] / step) + 1) * step
    grid = np.concatenate([
        _segments(np.column_stack([gx, np.full_like(gx, yr[0]), np.full_like(gx, zg)]),
                  np.column_stack([gx, np.full_like(gx, yr[1]), np.full_like(gx, zg)])),
        _segments(np.column_stack([np.full_like(gy, xr[0]), gy, np.full_like(gy, zg)]),
                  np.column_stack([np.full_like(gy, xr[1]), gy, np.full_like(gy, zg)])),
    ])
    return xr, yr, zr, grid


def _fault_masks(faults, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(stopped, stuck): (F, 4) booleans, rotor r failed / servo r frozen at the frame times (s)."""
    stopped = np.zeros((len(times), 4), dtype=bool)
    stuck = np.zeros((len(times), 4), dtype=bool)
    for f in faults:
        (stopped if f["kind"] == "rotor-failure" else stuck)[:, f["rotor"] - 1] |= times >= f["time"]
    return stopped, stuck


def _ghost_pose(run: Run, times: np.ndarray, params: VehicleParams, scale: float):
    """The reference pose at the frame times as a vehicle pose (its body box and hubs are drawn), or None."""
    ref = run.pose_at(times)
    if ref is None:
        return None
    x = np.zeros((len(times), 12))
    x[:, 9:12], x[:, 3:6] = ref[:, :3], ref[:, 3:6]
    return vehicle_pose(x, np.zeros((len(times), 8)), params, scale=scale, n_rim=4)


def _layers(pose, ghost, stopped: np.ndarray, stuck: np.ndarray) -> list[tuple[str, callable, dict]]:
    """The moving traces: (kind, vertices of frame f -> (K, 3) array [, per-frame extras], style).

    A rotor that has stopped is drawn grey with no thrust vector; a frozen servo's disc purple."""
    faulty = bool(stopped.any() or stuck.any())
    base = [(_CCW if SPIN_SIGNS[r] > 0 else _CW) for r in range(4)]

    def colors(f: int) -> list[str]:
        c = [_STOPPED if stopped[f, r] else _STUCK if stuck[f, r] else base[r] for r in range(4)]
        return [c[r] for r in range(4) for _ in range(N_RIM)]

    def arms(f: int) -> np.ndarray:
        return _segments(np.repeat(pose.cg[f][None], 4, 0), pose.hubs[f])

    def tips(f: int) -> np.ndarray:
        out = pose.tips[f].copy()
        out[stopped[f]] = np.nan
        return out

    di, dj, dk = _disc_triangles(N_RIM)
    rotors = "rotors (red: CCW 1, 3; blue: CW 2, 4" + ("; grey: stopped; purple: servo frozen)" if faulty else ")")
    out = [
        ("scatter3d", lambda f: pose.cg[: f + 1], dict(mode="lines", name="path flown", line=dict(color="#1f77b4", width=5))),
        ("scatter3d", lambda f: arms(f)[:2], dict(mode="lines", name="arm 1 (along x<sub>B</sub>)",
                                                 line=dict(color=_ARM1, width=9))),
        ("scatter3d", lambda f: arms(f)[3:], dict(mode="lines", name="arms 2, 3, 4", line=dict(color=_ARM, width=9))),
        ("mesh3d", lambda f: pose.body[f], dict(i=BOX_TRIANGLES[:, 0], j=BOX_TRIANGLES[:, 1], k=BOX_TRIANGLES[:, 2],
                                                color="#444", flatshading=True, name="body", showlegend=True)),
        ("mesh3d", lambda f: np.concatenate([pose.hubs[f][:, None, :], pose.discs[f][:, :N_RIM, :]], 1).reshape(-1, 3),
         dict(i=di, j=dj, k=dk, facecolor=colors(0), name=rotors, showlegend=True, flatshading=True,
              **({"_frame_extra": lambda f: {"facecolor": colors(f)}} if faulty else {}))),
        ("scatter3d", lambda f: _loops(pose.discs[f]), dict(mode="lines", name="rotor rims",
                                                           line=dict(color="#222", width=3), showlegend=False)),
        ("scatter3d", lambda f: _segments(pose.hubs[f], tips(f)),
         dict(mode="lines", name="thrust k<sub>p</sub>Ω<sub>i</sub>² (hover thrust = one arm)",
              line=dict(color=_THRUST, width=7))),
        ("scatter3d", tips, dict(mode="markers", name="thrust tips", showlegend=False,
                                 marker=dict(color=_THRUST, size=4, symbol="diamond"))),
    ]
    if ghost is not None:
        out += [
            ("mesh3d", lambda f: ghost.body[f], dict(i=BOX_TRIANGLES[:, 0], j=BOX_TRIANGLES[:, 1], k=BOX_TRIANGLES[:, 2],
                                                     color=_GHOST, opacity=0.35, flatshading=True, showlegend=True,
                                                     name="reference pose (ghost)")),
            # Arms 1-3 and 2-4 pass through the CG: 5 points, the rotors as markers at the hubs.
            ("scatter3d", lambda f: np.concatenate([ghost.hubs[f][[0, 2]], np.full((1, 3), np.nan),
                                                    ghost.hubs[f][[1, 3]]]),
             dict(mode="lines+markers", name="reference pose arms and rotors", showlegend=False,
                  line=dict(color=_GHOST, width=4), marker=dict(color=_GHOST, size=7, symbol="circle-open"))),
        ]
    return out


def viewer_figure(run: Run, params: VehicleParams, *, max_frames: int = MAX_FRAMES) -> ViewerData | None:
    """The 3D viewer of one recorded flight, or ``None`` when the states are not in the file.

    The scene's axes are fixed (equal scales, z up) so the camera never jumps during playback. For
    flights much larger than the vehicle the vehicle is magnified about its CG (``scale``), and the
    thrust is drawn ``thrust_scale`` m per N (times ``scale``): a hover thrust is an arm long. A
    flight with a pose reference (``pose_reference.csv``) also shows that pose as a translucent
    ghost vehicle; one through actuator faults (``summary.json`` ``faults``) draws a stopped rotor
    grey without thrust, and a frozen servo's disc purple, from the fault's time on.
    """
    X, U = run.states(), run.inputs()
    if X is None or U is None:
        return None
    # Samples after a divergence (non-finite, or beyond DRAWN_M from the origin) are not drawn: the
    # flight ends where it was last drawable.
    finite = np.all(np.isfinite(X), axis=1) & np.all(np.isfinite(U), axis=1) & _drawable(X[:, 9:12])
    n_ok = int(np.argmin(finite)) if not finite.all() else len(finite)
    if n_ok == 0:
        return None
    X, U = X[:n_ok], U[:n_ok]
    P = params
    t = run.t[:n_ok]
    ref = run.reference()
    ref = None if ref is None else ref[:n_ok]
    idx = frame_indices(t, max_frames)
    pos = X[:, 9:12]
    pts = pos if ref is None else np.vstack([pos, ref[:, 9:12]])
    pts = pts[_drawable(pts)]
    if len(pts) == 0:  # nothing finite to draw (a run that diverged at once)
        return None
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    extent = float(np.max(hi - lo))
    span = 2 * (1 + ROTOR_RADIUS) * P.l
    scale = max(1.0, extent / (5.0 * span))
    thrust_scale = P.l / (P.m * P.g / 4.0) if P.m * P.g > 0 else 1.0
    pose = vehicle_pose(X[idx], U[idx], P, scale=scale, thrust_scale=thrust_scale, n_rim=N_RIM)
    xr, yr, zr, grid = _scene_box(pts, pose, span, scale)
    times = np.asarray(t[idx], dtype=np.float64)
    faults = run.faults()
    stopped, stuck = _fault_masks(faults, times)
    layers = _layers(pose, _ghost_pose(run, times, P, scale), stopped, stuck)
    # The path flown so far is a prefix of one array per axis: the payload stores it once.
    path = [typed(pose.cg[:, c]) for c in range(3)]

    def dynamic(f: int) -> list[dict]:
        # Plain dicts of typed arrays: plotly's validation of hundreds of frames would cost
        # seconds and adds nothing to data built here.
        out = [{"type": layers[0][0], "x": path[0][: f + 1], "y": path[1][: f + 1], "z": path[2][: f + 1]}]
        for kind, vertices, style in layers[1:]:
            a = vertices(f)
            out.append({"type": kind, "x": typed(a[:, 0]), "y": typed(a[:, 1]), "z": typed(a[:, 2]),
                        **(style["_frame_extra"](f) if "_frame_extra" in style else {})})
        return out

    f32 = _f32
    static = [go.Scatter3d(x=f32(grid[:, 0]), y=f32(grid[:, 1]), z=f32(grid[:, 2]), mode="lines", name="ground grid",
                           line=dict(color="#a8b0b8", width=2), hoverinfo="skip", showlegend=True)]
    if ref is not None:
        r = ref[idx, 9:12]
        static.append(go.Scatter3d(x=f32(r[:, 0]), y=f32(r[:, 1]), z=f32(r[:, 2]), mode="lines", name="reference path",
                                   line=dict(color="#777", width=3, dash="dash"), hoverinfo="skip"))
    styled = []
    for kind, vertices, style in layers:
        a = vertices(0)
        trace = go.Scatter3d if kind == "scatter3d" else go.Mesh3d
        styled.append(trace(x=f32(a[:, 0]), y=f32(a[:, 1]), z=f32(a[:, 2]), hoverinfo="skip",
                            **{k: v for k, v in style.items() if k != "_frame_extra"}))
    data = static + styled
    dyn_idx = list(range(len(static), len(data)))
    frames = [{"name": str(f), "data": dynamic(f), "traces": dyn_idx} for f in range(len(idx))]
    axis = lambda title, rng: dict(title=dict(text=title), range=rng, autorange=False, backgroundcolor="#fafafa",  # noqa: E731
                                   showbackground=True, gridcolor="#e5e5e5", zerolinecolor="#bbb")
    fig = go.Figure(data=data)
    fig.update_layout(
        height=620, margin=dict(l=0, r=0, t=10, b=0), font=FONT, uirevision="viewer",
        legend=dict(x=0.01, y=0.99, bgcolor="rgba(255,255,255,0.75)", font=dict(size=11)),
        scene=dict(xaxis=axis("x<sub>E</sub> [m]", xr), yaxis=axis("y<sub>E</sub> [m]", yr),
                   zaxis=axis("z<sub>E</sub> [m] (up)", zr), aspectmode="manual", uirevision="viewer",
                   aspectratio=_aspect(xr, yr, zr),
                   camera=dict(eye=dict(x=0.75, y=-0.95, z=0.5), up=dict(x=0, y=0, z=1))),
    )
    info = [_readout(X[i], U[i], pose.thrust[f]) + _fault_text(faults, times[f]) for f, i in enumerate(idx)]
    return ViewerData(fig, frames, times, scale, thrust_scale, info)


def _fault_text(faults, t: float) -> str:
    """The faults in effect at ``t`` (s), for the readout line."""
    on = [f"{'rotor' if f['kind'] == 'rotor-failure' else 'servo'} {f['rotor']} "
          f"{'stopped' if f['kind'] == 'rotor-failure' else 'frozen'} at {f['time']:.2f} s" for f in faults if t >= f["time"]]
    return ("  ·  " + ", ".join(on)) if on else ""


def _readout(x, u, thrust) -> str:
    """One line for people under the viewer (degrees are for reading, not for programs)."""
    deg = lambda v: ", ".join(f"{math.degrees(a):+.1f}" for a in v)  # noqa: E731
    return (f"α = ({deg(u[4:8])})°  ·  T = ({', '.join(f'{v:.2f}' for v in thrust)}) N  ·  "
            f"φ, θ, ψ = ({deg(x[3:6])})°  ·  position ({x[9]:.2f}, {x[10]:.2f}, {x[11]:.2f}) m")
