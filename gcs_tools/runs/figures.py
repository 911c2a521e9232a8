"""Paper-style figures of one run, made from its timeseries.csv (never from in-memory state).

Step case (the paper's Fig. 3-5): step_response.png, errors.png, thrusts.png.
Circle case (Fig. 6-9): path_3d.png, tracking.png, errors.png, thrusts.png.
Figures are drawn with matplotlib's Agg canvas directly (no pyplot, so no global state and
no display needed). Long runs are decimated per line to a min/max envelope, which keeps
peaks and the envelope of chattering thrusts while drawing a bounded number of points.
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from autopilot.timeseries import read_csv
from gcs_tools.runs.metrics import wrap_angle

DPI = 120
MAX_POINTS = 2000  # per plotted line
CASES = ("step", "circle")

Columns = Mapping[str, np.ndarray]


def decimate(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """At most about max_points samples of (t, y): each bucket keeps its min and max, in time order."""
    n = len(t)
    bucket = -(-2 * n // max_points)  # ceil
    if bucket <= 2:
        return t, y
    nb = n // bucket
    body = y[: nb * bucket].reshape(nb, bucket)
    rows = np.arange(nb)[:, None]
    picks = np.sort(np.stack([np.argmin(body, axis=1), np.argmax(body, axis=1)], axis=1), axis=1)
    idx = (rows * bucket + picks).ravel()
    idx = np.concatenate([idx, np.arange(nb * bucket, n)])
    return t[idx], y[idx]


def _new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    return path


def _channels(c: Columns) -> dict[str, tuple[np.ndarray, np.ndarray, str]]:
    """(value, reference, y-label) of the four tracked channels; altitude is -z."""
    return {
        "x": (c["x"], c["x_ref"], "x north (m)"),
        "y": (c["y"], c["y_ref"], "y east (m)"),
        "altitude": (-c["z"], -c["z_ref"], "altitude (m)"),
        "yaw": (c["yaw"], c["yaw_ref"], "yaw (rad)"),
    }


def _plot(ax: Axes, t: np.ndarray, y: np.ndarray, *args: object, **kwargs: object) -> None:
    ax.plot(*decimate(t, np.asarray(y, dtype=float)), *args, **kwargs)


def _finish(ax: Axes, ylabel: str, xlabel: str = "time (s)") -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.4)
    ax.legend(loc="best", fontsize="small")


def _value_vs_ref(ax: Axes, t: np.ndarray, value: np.ndarray, ref: np.ndarray, ylabel: str) -> None:
    name = ylabel.split(" (")[0]
    _plot(ax, t, value, "C0-", lw=1.5, label=name)
    _plot(ax, t, ref, "k--", lw=1.2, label=f"{name} reference")
    ax.set_title(name)
    _finish(ax, ylabel)


def step_response(c: Columns, path: Path, title: str) -> Path:
    """x, y, altitude and yaw against their references, with roll and pitch (Fig. 3)."""
    fig = _new_figure(10, 9)
    grid = fig.add_gridspec(3, 2)
    t = c["t"]
    for i, (value, ref, label) in enumerate(_channels(c).values()):
        _value_vs_ref(fig.add_subplot(grid[i // 2, i % 2]), t, value, ref, label)
    ax = fig.add_subplot(grid[2, :])
    _plot(ax, t, c["roll"], "C1-", lw=1.2, label="roll")
    _plot(ax, t, c["pitch"], "C2-", lw=1.2, label="pitch")
    ax.set_title("attitude")
    _finish(ax, "angle (rad)")
    fig.suptitle(title)
    return _save(fig, path)


def tracking(c: Columns, path: Path, title: str) -> Path:
    """x, y, altitude and yaw against their references (Fig. 7)."""
    fig = _new_figure(10, 7)
    t = c["t"]
    axes = fig.subplots(2, 2).ravel()
    for ax, (value, ref, label) in zip(axes, _channels(c).values()):
        _value_vs_ref(ax, t, value, ref, label)
    fig.suptitle(title)
    return _save(fig, path)


def errors(c: Columns, path: Path, title: str) -> Path:
    """Tracking errors e = ref - value of x, y, altitude and yaw (Fig. 4 / Fig. 8)."""
    fig = _new_figure(10, 7)
    t = c["t"]
    axes = fig.subplots(2, 2).ravel()
    for ax, (key, (value, ref, label)) in zip(axes, _channels(c).items()):
        err = wrap_angle(ref - value) if key == "yaw" else ref - value
        unit = label.split(" (")[1].rstrip(")")
        _plot(ax, t, err, "C3-", lw=1.2, label=f"e_{key} = ref - {key}")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_title(f"{key} error")
        _finish(ax, f"{key} error ({unit})")
    fig.suptitle(title)
    return _save(fig, path)


def thrusts(c: Columns, path: Path, title: str, thrust_max_N: float | None) -> Path:
    """Commanded rotor thrusts T1..T8, with the rotor limit when known (Fig. 5 / Fig. 9)."""
    fig = _new_figure(10, 5)
    ax = fig.subplots()
    t = c["t"]
    for i in range(1, 9):
        _plot(ax, t, c[f"T{i}"], lw=1.0, label=f"T{i}")
    if thrust_max_N is not None:
        ax.axhline(thrust_max_N, color="k", ls="--", lw=1.2, label=f"T_max = {thrust_max_N:.2f} N")
    _finish(ax, "thrust (N)")
    ax.legend(loc="best", fontsize="small", ncol=3)
    fig.suptitle(title)
    return _save(fig, path)


def path_3d(c: Columns, path: Path, title: str) -> Path:
    """3-D path, altitude up, against the dashed reference path (Fig. 6)."""
    fig = _new_figure(8, 7)
    ax = fig.add_subplot(projection="3d")
    t = c["t"]
    for (xs, ys, zs), style, label in (
        ((c["x"], c["y"], -c["z"]), dict(color="C0", ls="-", lw=1.5), "vehicle"),
        ((c["x_ref"], c["y_ref"], -c["z_ref"]), dict(color="k", ls="--", lw=1.2), "reference"),
    ):
        step = max(1, len(t) // MAX_POINTS)
        ax.plot(xs[::step], ys[::step], zs[::step], label=label, **style)
    ax.set_xlabel("x north (m)")
    ax.set_ylabel("y east (m)")
    ax.set_zlabel("altitude (m)")
    ax.legend(loc="upper left", fontsize="small")
    fig.suptitle(title)
    return _save(fig, path)


def make_figures(csv_path: str | Path, case: str, out_dir: str | Path,
                 thrust_max_N: float | None = None) -> list[Path]:
    """Draw the case's paper-style PNGs from a timeseries.csv into out_dir; return their paths."""
    if case not in CASES:
        raise ValueError(f"unknown case '{case}', expected one of {CASES}")
    c = read_csv(csv_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = Path(csv_path).parent.name or str(csv_path)
    if case == "step":
        return [
            step_response(c, out / "step_response.png", f"Case 1 step: response ({run})"),
            errors(c, out / "errors.png", f"Case 1 step: tracking errors ({run})"),
            thrusts(c, out / "thrusts.png", f"Case 1 step: rotor thrusts ({run})", thrust_max_N),
        ]
    return [
        path_3d(c, out / "path_3d.png", f"Case 2 circle: path ({run})"),
        tracking(c, out / "tracking.png", f"Case 2 circle: tracking ({run})"),
        errors(c, out / "errors.png", f"Case 2 circle: tracking errors ({run})"),
        thrusts(c, out / "thrusts.png", f"Case 2 circle: rotor thrusts ({run})", thrust_max_N),
    ]
