"""The one numeric-CSV reader behind the cell-record and OCV loaders: the same one-line errors for
both (a missing column named, a bad line named, a non-finite value refused)."""

from __future__ import annotations

from pathlib import Path

import pytest

from controller.errors import DataError
from sim_harness.datasets.loaders import read_numeric_csv
from sim_harness.identify.drive import load_ocv_csv


def test_columns_in_the_asked_order_whatever_the_file_order(tmp_path: Path) -> None:
    p = tmp_path / "x.csv"
    p.write_text("note,b,a\nx,2,1\n\n,4,3\n", encoding="utf-8")
    assert read_numeric_csv(p, "data file", ("a", "b")) == (["a", "b"], [[1.0, 2.0], [3.0, 4.0]])
    assert read_numeric_csv(p, "data file", ("a",), ("c", "b")) == (
        ["a", "b"], [[1.0, 2.0], [3.0, 4.0]])


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("soc\n0,3.0\n1,4.2\n", "missing column(s) ocv_v (expected header soc, ocv_v)"),
        ("soc,ocv_v\n0,3.0\n0.5,x\n1,4.2\n", "line 3: expected numbers in columns soc, ocv_v"),
        ("soc,ocv_v\n0,3.0\nnan,3.5\n1,4.2\n", "line 3: non-finite value"),
        ("soc,ocv_v\n0,3.0\n", "need at least 2 OCV points"),
        ("soc,ocv_v\n0,0\n1,4.2\n", "ocv_v must be positive numbers"),
    ],
)
def test_ocv_file_errors_are_one_line(tmp_path: Path, text: str, expected: str) -> None:
    p = tmp_path / "ocv.csv"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(DataError) as err:
        load_ocv_csv(p)
    assert expected in str(err.value) and "\n" not in str(err.value)


def test_missing_and_binary_files_are_one_line(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=r"OCV file not found: .*missing\.csv"):
        load_ocv_csv(tmp_path / "missing.csv")
    p = tmp_path / "binary.csv"
    p.write_bytes(b"soc,ocv_v\n\xff\xfe\x00\n")
    with pytest.raises(DataError, match="not a UTF-8 text CSV"):
        load_ocv_csv(p)
