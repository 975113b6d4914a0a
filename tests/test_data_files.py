"""One loader per kind of data file: the same unit and sanity checks in every command that reads
cell records or trips, `diagnose battery` reading the Panasonic .mat files as `validate battery`
does, and `powerctl data convert` (.mat → generic CSV)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main
from controller.errors import DataError
from sim_harness.datasets.loaders import load_record
from sim_harness.diagnose.battery import CellData
from sim_harness.diagnose.synthetic import (
    VEHICLE_TRUE,
    battery_pair,
    vehicle_trip,
)
from sim_harness.vehicle.trip import write_generic_trip
from tests.cli_fixtures import write_cell_mat as _cell_mat
from tests.conftest import write_ocv_csv

CAPACITY_AH = 2.9
CELL_PARAMS = "config/cells/panasonic_18650pf_2rc.json"
VEHICLE_PARAMS = "config/vehicles/bmw_i3.json"


def _cell_csv(path: Path, d: CellData, scale_i: float = 1.0, scale_v: float = 1.0) -> Path:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "current_a", "voltage_v", "temperature_c"])
        for row in zip(d.time_s, d.current_a * scale_i, d.voltage_v * scale_v, d.temperature_c,
                       strict=True):
            w.writerow([f"{x:.10g}" for x in row])
    return path


@pytest.fixture(scope="module")
def cells(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("cells")
    pair = battery_pair(seed=5, hidden=(), duration_s=600.0)
    return {
        "dir": d,
        "csv": _cell_csv(d / "cal.csv", pair.cal),
        "mat": _cell_mat(d / "cal.mat", pair.cal),
        "val": _cell_csv(d / "val.csv", pair.val),
        "mv_ma": _cell_csv(d / "mv_ma.csv", pair.cal, scale_i=1000.0, scale_v=1000.0),
        "mv": _cell_csv(d / "mv.csv", pair.cal, scale_v=1000.0),
        "ocv": write_ocv_csv(d / "ocv.csv"),
    }


def _one_line_error(capsys: pytest.CaptureFixture[str], code: int) -> str:
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert "\n" not in err and "Traceback" not in err, err
    return err


# ----------------------------------------------------------------------------- cell records
@pytest.mark.parametrize(("name", "expect"), [("mv_ma", "mA given?"), ("mv", "mV given?")])
def test_every_battery_command_refuses_the_wrong_units_alike(
        cells: dict[str, Path], name: str, expect: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    bad = str(cells[name])
    validate = main(["validate", "battery", "--params", CELL_PARAMS, "--data", bad, "--no-ekf",
                     "--jobs", "1", "--initial-soc", "1"])
    err_validate = _one_line_error(capsys, validate)
    diagnose = main(["diagnose", "battery", "--data", bad, "--validate", str(cells["val"]),
                     "--ocv", str(cells["ocv"]), "--capacity-ah", str(CAPACITY_AH),
                     "--json", str(cells["dir"] / "x.json"), "--quiet"])
    err_diagnose = _one_line_error(capsys, diagnose)
    fit = main(["fit", "battery", "--drive", bad, "--ocv", str(cells["ocv"]), "--capacity-ah",
                str(CAPACITY_AH), "--out", str(cells["dir"] / "p.json")])
    err_fit = _one_line_error(capsys, fit)
    for err in (err_validate, err_diagnose, err_fit):
        assert expect in err and "mv" in err, err
    assert not (cells["dir"] / "x.json").exists() and not (cells["dir"] / "p.json").exists()


def test_kelvin_temperature_is_refused(tmp_path: Path) -> None:
    pair = battery_pair(seed=5, hidden=(), duration_s=120.0)
    d = pair.cal
    hot = CellData(name="k", time_s=d.time_s, current_a=d.current_a, voltage_v=d.voltage_v,
                   temperature_c=d.temperature_c + 273.15, mask=d.mask)
    with pytest.raises(DataError, match="kelvin given"):
        load_record(_cell_csv(tmp_path / "k.csv", hot), capacity_ah=CAPACITY_AH)


def test_diagnose_battery_reads_the_mat_record_as_its_csv(
        cells: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    reports = []
    for kind in ("csv", "mat"):
        out = cells["dir"] / f"diag_{kind}.json"
        code = main(["diagnose", "battery", "--data", str(cells[kind]), "--validate",
                     str(cells["val"]), "--ocv", str(cells["ocv"]), "--capacity-ah",
                     str(CAPACITY_AH), "--max-steps", "1", "--json", str(out), "--quiet"])
        assert code == 0, capsys.readouterr().err
        reports.append(json.loads(out.read_text()))
    csv_rep, mat_rep = reports
    assert mat_rep["baseline"]["rmse"] == pytest.approx(csv_rep["baseline"]["rmse"], rel=1e-6)
    assert [s["effect"] for s in mat_rep["steps"]] == [s["effect"] for s in csv_rep["steps"]]


def test_data_convert_writes_what_the_loader_reads_back(
        cells: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    out = cells["dir"] / "converted"
    code = main(["data", "convert", str(cells["mat"]), "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    assert "wrote" in capsys.readouterr().out
    csv_path = out / "cal.csv"
    assert csv_path.read_text().splitlines()[0] == "time_s,current_a,voltage_v,temperature_c"
    mat, back = load_record(cells["mat"]), load_record(csv_path)
    assert len(back) == len(mat)
    for a, b in ((mat.time_s, back.time_s), (mat.current_a, back.current_a),
                 (mat.voltage_v, back.voltage_v), (mat.temperature_c, back.temperature_c)):
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-9)
    assert np.mean(back.current_a) > 0.0  # discharge positive (the .mat logs it negative)


@pytest.mark.parametrize(("make", "expect"), [
    (lambda d: d / "a.csv", "expected a Panasonic .mat record ending in .mat"),
    (lambda d: d / "missing.mat", "not found"),
])
def test_data_convert_bad_input_is_one_line(cells: dict[str, Path], make: object, expect: str,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    src = make(cells["dir"])  # type: ignore[operator]
    if src.suffix == ".csv":
        src.write_text("x\n")
    out = cells["dir"] / "never"
    err = _one_line_error(capsys, main(["data", "convert", str(src), "--out", str(out)]))
    assert expect in err, err
    assert not out.exists()


def test_data_convert_junk_mat_is_one_line(cells: dict[str, Path],
                                          capsys: pytest.CaptureFixture[str]) -> None:
    junk = cells["dir"] / "junk.mat"
    junk.write_bytes(b"\x00\x01 not a mat file")
    err = _one_line_error(capsys, main(["data", "convert", str(junk), "--out",
                                        str(cells["dir"] / "j")]))
    assert "junk.mat" in err and "MATLAB" in err, err


# ----------------------------------------------------------------------------- trips
@pytest.fixture(scope="module")
def trips(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("trips")
    rng = np.random.default_rng(8)
    good = vehicle_trip(rng, (), 1200.0, "good")
    stuck = vehicle_trip(rng, (), 1200.0, "stuck")
    stuck.current_a = np.full_like(stuck.current_a, 10.0)  # frozen while moving: all excluded
    paths = {"dir": d, "good": d / "good.csv", "stuck": d / "stuck.csv"}
    write_generic_trip(good, paths["good"])
    write_generic_trip(stuck, paths["stuck"])
    return paths


def test_every_vehicle_command_refuses_an_all_excluded_trip(
        trips: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    stuck, good, d = str(trips["stuck"]), str(trips["good"]), trips["dir"]
    mass = str(VEHICLE_TRUE["mass_kg"])
    runs = [
        ["validate", "vehicle", "--params", VEHICLE_PARAMS, "--data", stuck,
         "--json", str(d / "v.json")],
        ["fit", "vehicle", "--data", stuck, "--mass-kg", mass, "--out", str(d / "f.json")],
        ["diagnose", "vehicle", "--data", good, "--validate", stuck, "--mass-kg", mass,
         "--json", str(d / "d.json"), "--quiet"],
        ["diagnose", "vehicle", "--data", stuck, "--validate", good, "--mass-kg", mass,
         "--json", str(d / "d.json"), "--quiet"],
    ]
    for argv in runs:
        err = _one_line_error(capsys, main(argv))
        assert "stuck.csv" in err and "0 of" in err and "usable" in err, (argv, err)
        assert "stuck current" in err, err
    assert not any((d / f).exists() for f in ("v.json", "f.json", "d.json"))


def test_validate_vehicle_still_scores_a_good_trip(trips: dict[str, Path],
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["validate", "vehicle", "--params", VEHICLE_PARAMS, "--data", str(trips["good"])])
    out = capsys.readouterr().out
    assert code == 0 and "nan" not in out.lower(), out
