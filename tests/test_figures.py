"""Figures are drawn from the CSV file: the expected PNGs exist, are sized and not blank."""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from autopilot.timeseries import TimeseriesError, write_csv
from gcs_tools.runs.figures import DPI, decimate, make_figures
from synthetic_flight import synthetic_columns

EXPECTED = {
    "step": ["step_response.png", "errors.png", "thrusts.png"],
    "circle": ["path_3d.png", "tracking.png", "errors.png", "thrusts.png"],
}


def png_size(path: Path) -> tuple[int, int]:
    """Width and height from the PNG's IHDR chunk."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", head[16:24])


@pytest.mark.parametrize("case", ["step", "circle"])
def test_case_figures_are_written_from_the_csv(tmp_path: Path, case: str) -> None:
    (tmp_path / "run").mkdir()
    csv = write_csv(tmp_path / "run" / "timeseries.csv", synthetic_columns(case, duration=12.0))
    paths = make_figures(csv, case, tmp_path / "figs", thrust_max_N=9.8)
    assert [p.name for p in paths] == EXPECTED[case]
    for p in paths:
        assert p.parent == tmp_path / "figs"
        width, height = png_size(p)
        assert width >= 6 * DPI and height >= 4 * DPI
        assert p.stat().st_size > 20_000
        pixels = imread(p)[..., :3]
        # a plot, not a blank canvas: a good share of pixels is not background white
        assert np.mean(pixels.min(axis=2) < 0.9) > 0.01


def test_figures_follow_the_file_not_memory(tmp_path: Path) -> None:
    """Two different CSVs give two different pictures."""
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    c = synthetic_columns("step", duration=6.0)
    write_csv(tmp_path / "a" / "timeseries.csv", c)
    c["x"] = c["x"] * 0.5
    write_csv(tmp_path / "b" / "timeseries.csv", c)
    a = make_figures(tmp_path / "a" / "timeseries.csv", "step", tmp_path / "a")[0]
    b = make_figures(tmp_path / "b" / "timeseries.csv", "step", tmp_path / "b")[0]
    assert a.read_bytes() != b.read_bytes()


def test_unknown_case_and_bad_csv_are_errors(tmp_path: Path) -> None:
    csv = tmp_path / "timeseries.csv"
    write_csv(csv, synthetic_columns("step", duration=1.0))
    with pytest.raises(ValueError, match="unknown case"):
        make_figures(csv, "hover", tmp_path)
    csv.write_text("t,x\n0,1\n")
    with pytest.raises(TimeseriesError, match=":1:"):
        make_figures(csv, "step", tmp_path)


def test_decimate_bounds_points_and_keeps_extremes() -> None:
    t = np.arange(20_000) * 0.002
    y = np.sin(t) + np.where(np.arange(20_000) % 2 == 0, 0.3, -0.3)  # chattering signal
    y[12_345] = 5.0
    td, yd = decimate(t, y, max_points=2000)
    assert len(td) <= 2000 + 20
    assert np.all(np.diff(td) > 0)
    assert yd.max() == 5.0 and yd.min() == y.min()
    short_t, short_y = decimate(t[:1000], y[:1000], max_points=2000)
    assert len(short_t) == 1000
