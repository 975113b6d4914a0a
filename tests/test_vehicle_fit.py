"""Identification on synthetic data, trip loaders, data-quality detectors, CLI one-liners."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main as powerctl
from controller.errors import DataError
from controller.vehicle.params import load_vehicle_parameters
from sim_harness.vehicle.evaluate import evaluate_trip
from sim_harness.vehicle.identify import identify, refine_energy
from sim_harness.vehicle.pipeline import FULL_REFINED, start_parameters
from sim_harness.vehicle.quality import check_and_repair
from sim_harness.vehicle.signals import trip_signals
from sim_harness.vehicle.synthetic import TRUE, TRUE_FULL, synthetic_trip
from sim_harness.vehicle.trip import Trip, load_trip, write_generic_trip

BMW_HEADER = ("Time [s];Velocity [km/h];Elevation [m];Throttle [%];Motor Torque [Nm];"
              "Longitudinal Acceleration [m/s^2];Regenerative Braking Signal ;Battery Voltage [V];"
              "Battery Current [A];Battery Temperature [°C];SoC [%];Heating Power CAN [kW];"
              "AirCon Power [kW];Ambient Temperature [°C]")


def test_paper_procedure_recovers_known_parameters() -> None:
    """With the equivalent mass known, A, C and η come back; m_r itself is not identifiable from
    power and speed alone (the data fix A/M, C/M and η/M: docs/vehicle.md), so with m_r unknown
    the procedure settles at m_r = 0 with A, C, η scaled by m/(m + m_r) — and predicts the same."""
    truth = replace(TRUE, mass_kg=TRUE.equivalent_mass_kg, rotating_mass_kg=0.0)
    trip = synthetic_trip(truth)
    check_and_repair(trip)
    sig = trip_signals(trip)
    fitted, info = identify([sig], start_parameters("baseline", truth.mass_kg, "synthetic"),
                            fit_temperature=False, fit_base=False)
    assert fitted.road_load_a_n == pytest.approx(truth.road_load_a_n, rel=0.03)
    assert fitted.road_load_c_n_per_mps2 == pytest.approx(truth.road_load_c_n_per_mps2, rel=0.03)
    assert fitted.drive_efficiency == pytest.approx(truth.drive_efficiency, rel=0.03)
    assert info["iterations"]
    row, _ = evaluate_trip(fitted, trip, sig)
    assert abs(row.distance_error_pct) < 1.0
    assert row.speed_rmse_mps < 0.3
    # unknown m_r: ratios to the equivalent mass are what the data determine
    trip = synthetic_trip(TRUE)
    check_and_repair(trip)
    sig = trip_signals(trip)
    fitted, _ = identify([sig], start_parameters("baseline", TRUE.mass_kg, "synthetic"),
                         fit_temperature=False, fit_base=False)
    m_true, m_fit = TRUE.equivalent_mass_kg, fitted.equivalent_mass_kg
    assert fitted.road_load_a_n / m_fit == pytest.approx(TRUE.road_load_a_n / m_true, rel=0.03)
    assert fitted.drive_efficiency / m_fit == pytest.approx(TRUE.drive_efficiency / m_true,
                                                            rel=0.03)
    row, _ = evaluate_trip(fitted, trip, sig)
    assert abs(row.distance_error_pct) < 1.0


def test_full_model_refinement_recovers_regen_and_base_load() -> None:
    trip = synthetic_trip(TRUE_FULL, aux_w=800.0, grade_sin=0.01)
    check_and_repair(trip)
    sig = trip_signals(trip)
    start = replace(start_parameters("full", TRUE_FULL.mass_kg, "synthetic"),
                    air_density_temperature=False)
    fitted, _ = identify([sig], start, fit_temperature=False, fit_base=True)
    fitted, _ = refine_energy(replace(fitted, rotating_mass_kg=TRUE_FULL.rotating_mass_kg),
                              [sig], [k for k in FULL_REFINED if k not in (
                                  "rotating_mass_kg", "rolling_temp_coeff_per_k")])
    assert fitted.drive_efficiency == pytest.approx(0.85, rel=0.03)
    assert fitted.regen_efficiency == pytest.approx(0.75, rel=0.05)
    assert fitted.aux_base_power_w == pytest.approx(400.0, abs=60.0)
    assert fitted.road_load_a_n == pytest.approx(150.0, rel=0.08)


def _write_bmw(path: Path, rows: list[list[float]]) -> None:
    lines = [BMW_HEADER] + [";".join(f"{x:g}" for x in r) for r in rows]
    path.write_bytes(("\n".join(lines) + "\n").encode("cp1252"))


def _bmw_rows(n: int = 200) -> list[list[float]]:
    rows = []
    for k in range(n):
        v_kmh = min(50.0, 0.5 * k)
        rows.append([0.1 * k, v_kmh, 500.0, 10, 20, 0.1, 0, 380.0, -25.0, 20, 80.0, 0.5, 0.2,
                     15.0])
    return rows


def test_bmw_loader_converts_units_and_sign(tmp_path: Path) -> None:
    f = tmp_path / "TripX.csv"
    _write_bmw(f, _bmw_rows())
    trip = load_trip(f)
    assert trip.source_format == "bmw-i3"
    assert trip.current_a[0] == pytest.approx(25.0)  # discharge positive inside
    assert trip.speed_mps[-1] == pytest.approx(50.0 / 3.6)
    assert trip.aux_power_w is not None and trip.aux_power_w[0] == pytest.approx(700.0)
    assert trip.ambient_temp_c is not None and trip.ambient_temp_c[0] == 15.0
    assert trip.channels["soc_bms_pct"][0] == 80.0


def test_generic_round_trip(tmp_path: Path) -> None:
    trip = synthetic_trip(TRUE, repeats=1)
    f = tmp_path / "g.csv"
    write_generic_trip(trip, f)
    back = load_trip(f)
    assert back.source_format == "generic"
    assert np.allclose(back.speed_mps, trip.speed_mps, atol=1e-4)
    assert np.allclose(back.current_a, trip.current_a, rtol=1e-5)
    assert back.aux_power_w is not None


@pytest.mark.parametrize(("text", "message"), [
    ("time_s,speed_mps,voltage_v,current_a\n0,1,2,3\n", "missing column 'elevation_m'"),
    ("time_s,speed_mps,voltage_v,current_a,elevation_m\n" + "".join(
        f"{k},1,350,{'x' if k == 3 else 1},0\n" for k in range(12)),
     "row 5, column 'current_a' = 'x', expected a number"),
    ("time_s,speed_mps,voltage_v,current_a,elevation_m\n" + "".join(
        f"{k if k != 5 else 2},1,350,1,0\n" for k in range(12)), "time not increasing"),
    ("time_s,speed_mps,voltage_v,current_a,elevation_m\n0,1,350,1,0\n", "expected at least 10"),
    ("", "empty file"),
])
def test_generic_loader_bad_input(tmp_path: Path, text: str, message: str) -> None:
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(DataError, match=message) as info:
        load_trip(f)
    assert "\n" not in str(info.value)


def test_missing_file_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="cannot read"):
        load_trip(tmp_path / "nope.csv")


def _trip_for_quality() -> Trip:
    trip = synthetic_trip(TRUE, repeats=2)
    n = trip.n
    # a straight-line fill over 39–199 samples' worth of time (like TripB02), all channels
    s, e = 400, 700
    for arr in (trip.speed_mps, trip.voltage_v, trip.current_a):
        arr[s:e] = np.linspace(arr[s], arr[e], e - s)
    trip.current_a[s:e] = np.linspace(20.0, 60.0, e - s)
    trip.voltage_v[s:e] = np.linspace(350.0, 340.0, e - s)
    trip.speed_mps[1500] += 5.0  # one-sample speed spike
    heat = 150.0 + 20.0 * np.sin(np.arange(n) * 0.01)
    heat[1000:1008] = 4000.0  # a < 1 s glitch
    trip.channels["heating_power_w"] = heat
    trip.channels["aircon_power_w"] = np.zeros(n)
    trip.source_format = "bmw-i3"
    return trip


def test_quality_detectors_and_repairs() -> None:
    trip = _trip_for_quality()
    report = check_and_repair(trip)
    kinds = {(f.kind, f.channel) for f in report.findings}
    assert ("linear fill", "speed/V/I") in kinds
    assert ("spike", "speed") in kinds
    assert ("spike", "heating_power_w") in kinds
    assert trip.valid is not None and not trip.valid[450:650].any() and trip.valid[:390].all()
    assert any(r >= 690 for r in trip.restarts)
    assert trip.speed_mps[1500] < trip.speed_mps[1499] + 1.0
    assert trip.aux_power_w is not None and abs(trip.aux_power_w[1004] - 150.0) < 25.0
    assert 0.0 < report.excluded_fraction < 0.1


def test_stuck_and_inconsistent_aux_channel_is_dropped() -> None:
    trip = synthetic_trip(TRUE, repeats=2)
    trip.channels["heating_power_w"] = np.full(trip.n, 5320.0)  # frozen, above battery power
    trip.channels["aircon_power_w"] = np.full(trip.n, 0.0)
    trip.source_format = "bmw-i3"
    report = check_and_repair(trip)
    assert any(f.channel == "heating_power_w" and "dropped" in f.action
               for f in report.findings)
    assert trip.aux_power_w is not None and float(np.max(trip.aux_power_w)) == 0.0


def test_generic_aux_above_battery_at_standstill_is_dropped() -> None:
    trip = synthetic_trip(TRUE, repeats=2)
    aux = np.where(trip.speed_mps < 0.1, 3000.0, 100.0) + (np.arange(trip.n) % 7).astype(float)
    trip.aux_power_w = aux
    report = check_and_repair(trip)
    assert any(f.kind == "inconsistent" for f in report.findings)
    assert trip.aux_power_w is not None and float(np.max(trip.aux_power_w)) == 0.0


def test_cli_fit_and_validate_round_trip(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    trip = synthetic_trip(TRUE)
    f = tmp_path / "trip.csv"
    write_generic_trip(trip, f)
    out = tmp_path / "v.json"
    assert powerctl(["fit", "vehicle", "--data", str(f), "--mass-kg", "1200", "--model",
                     "baseline", "--out", str(out), "--validate", str(f)]) == 0
    params = load_vehicle_parameters(out)
    assert params.provenance["fit_files"][0]["file"] == "trip.csv"
    assert len(params.provenance["fit_files"][0]["sha256"]) == 64
    assert params.provenance["validation_files"][0]["file"] == "trip.csv"
    js = tmp_path / "m.json"
    assert powerctl(["validate", "vehicle", "--params", str(out), "--data", str(f),
                     "--json", str(js)]) == 0
    import json

    rows = json.loads(js.read_text())["trips"]
    assert set(rows[0]) == {"file", "speed_rmse_mps", "r2", "distance_measured_km",
                            "distance_model_km", "distance_error_pct", "energy_error_pct"}
    assert abs(rows[0]["distance_error_pct"]) < 1.0
    capsys.readouterr()


@pytest.mark.parametrize("argv_tail", [
    ["--params", "{missing}", "--data", "{trip}"],
    ["--params", "{params}", "--data", "{missing}"],
    ["--params", "{params}", "--data", "{trip}", "--battery", "{missing}"],
    ["--params", "{trip}", "--data", "{trip}"],
])
def test_cli_validate_bad_input_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                         argv_tail: list[str]) -> None:
    trip = tmp_path / "trip.csv"
    write_generic_trip(synthetic_trip(TRUE, repeats=1), trip)
    params = tmp_path / "p.json"
    from controller.vehicle.params import save_vehicle_parameters

    save_vehicle_parameters(TRUE, params)
    names = {"trip": str(trip), "params": str(params), "missing": str(tmp_path / "absent")}
    argv = ["validate", "vehicle"] + [a.format(**names) for a in argv_tail]
    assert powerctl(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("powerctl: error:") and "\n" not in err


def test_cli_fit_bad_mass_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    trip = tmp_path / "trip.csv"
    write_generic_trip(synthetic_trip(TRUE, repeats=1), trip)
    assert powerctl(["fit", "vehicle", "--data", str(trip), "--mass-kg", "-5", "--out",
                     str(tmp_path / "o.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--mass-kg" in err and "\n" not in err
