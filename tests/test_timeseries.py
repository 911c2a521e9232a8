"""timeseries.csv: column contract, precision, order and errors that name file and line."""
from __future__ import annotations

import numpy as np
import pytest

from octo_core.timeseries import EXTRA_COLUMNS, TIMESERIES_COLUMNS, TimeseriesError, read_csv, write_csv


def columns(n: int = 500, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    c = {name: rng.normal(0.0, 3.0, n) for name in (*TIMESERIES_COLUMNS, *EXTRA_COLUMNS)}
    c["t"] = np.arange(n) * 0.002
    c["landed"] = (np.arange(n) < 10).astype(float)
    return c


def test_round_trip_keeps_order_and_precision(tmp_path) -> None:
    c = columns()
    c["x"][0] = 123.456789012345678  # 1e-9 m accuracy even at 100 m from home
    path = write_csv(tmp_path / "timeseries.csv", c)
    back = read_csv(path)
    assert list(back) == list(c)
    for name in c:
        np.testing.assert_allclose(back[name], c[name], rtol=1e-11, atol=1e-12)
    assert abs(back["x"][0] - c["x"][0]) < 1e-9
    header = path.read_text().splitlines()[0]
    assert header.startswith(",".join(TIMESERIES_COLUMNS) + ",roll_ref")
    landed = list(c).index("landed")
    assert path.read_text().splitlines()[1].split(",")[landed] == "1"  # flags stay integers


def test_missing_or_misplaced_contract_column_is_named(tmp_path) -> None:
    c = columns(5)
    del c["w3"]
    with pytest.raises(ValueError, match="'w3'"):
        write_csv(tmp_path / "a.csv", c)
    c = columns(5)
    moved = {"roll_ref": c.pop("roll_ref"), **c}
    with pytest.raises(ValueError, match="'roll_ref'"):
        write_csv(tmp_path / "b.csv", moved)
    c = columns(5)
    c["T4"] = c["T4"][:3]
    with pytest.raises(ValueError, match="'T4'"):
        write_csv(tmp_path / "c.csv", c)


def test_empty_series_round_trips(tmp_path) -> None:
    c = {name: np.empty(0) for name in TIMESERIES_COLUMNS}
    back = read_csv(write_csv(tmp_path / "e.csv", c))
    assert list(back) == list(TIMESERIES_COLUMNS)
    assert all(v.size == 0 for v in back.values())


@pytest.mark.parametrize(("mangle", "line", "what"), [
    (lambda rows: rows.__setitem__(3, rows[3] + ",7"), 4, "fields"),
    (lambda rows: rows.__setitem__(5, rows[5].replace(",", ",abc,", 1).rsplit(",", 1)[0]), 6, "'abc'"),
    (lambda rows: rows.__setitem__(0, rows[0].replace("yaw_ref", "psi_ref")), 1, "header"),
    (lambda rows: rows.__setitem__(0, rows[0] + ",status"), 1, "duplicate"),
])
def test_malformed_file_names_file_and_line(tmp_path, mangle, line, what) -> None:
    path = write_csv(tmp_path / "bad.csv", columns(10))
    rows = path.read_text().splitlines()
    mangle(rows)
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(TimeseriesError, match=what) as err:
        read_csv(path)
    assert f"{path}:{line}:" in str(err.value)
