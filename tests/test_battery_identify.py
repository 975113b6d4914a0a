"""Identification: C/20 OCV, HPPC pulse fits, capacity from rests, drive-record fit, CLI."""

from __future__ import annotations

import csv
import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from controller.battery.ecm import simulate
from controller.battery.params import CellParameters, load_cell_parameters
from controller.battery.tables import Table1D, Table2D
from controller.cli import main
from sim_harness.datasets.loaders import CellRecord
from sim_harness.identify.hppc import find_pulse_sets, fit_hppc
from sim_harness.identify.ocv import ocv_from_slow_cycle
from sim_harness.identify.rests import fit_rests

REPO = Path(__file__).resolve().parents[1]
SOC = np.linspace(0.0, 1.0, 21)
OCV = 3.0 + 1.1 * SOC + 0.1 * np.sin(3.0 * SOC)  # monotone synthetic OCV [V]
TRUE = {"r0": 0.025, "r1": 0.012, "tau1": 3.0, "r2": 0.020, "tau2": 90.0}
Q_AH = 2.8


def cell(n_rc: int = 2, temp_c: float = 25.0) -> CellParameters:
    def const(v: float) -> Table2D:
        return Table2D([0.5], [temp_c], [[v]])

    rs = (const(TRUE["r1"]), const(TRUE["r2"]))[:n_rc]
    taus = (const(TRUE["tau1"]), const(TRUE["tau2"]))[:n_rc]
    return CellParameters(
        name="synthetic",
        chemistry="test",
        n_rc=n_rc,
        capacity_ah=Table1D([temp_c], [Q_AH]),
        ocv_v=Table2D(SOC, [temp_c], OCV.reshape(-1, 1)),
        r0_ohm=const(TRUE["r0"]),
        r_rc_ohm=rs,
        tau_rc_s=taus,
        voltage_min_v=2.5,
        voltage_max_v=4.2,
        max_discharge_current_a=20.0,
        max_charge_current_a=5.0,
        provenance={"source": "test", "method": "synthetic"},
    )


def synthetic_hppc(levels: tuple[float, ...] = (0.9, 0.6, 0.3)) -> CellRecord:
    """Pulse sets (1.45 A and 2.9 A, 10 s) at each SoC level, the hidden discharge cut out."""
    params = cell()
    t_all, i_all, v_all, ah_all = [], [], [], []
    t0 = 0.0
    for soc in levels:
        t_parts = [np.arange(0.0, 2.0, 0.1)]
        i_parts = [np.zeros(20)]
        t_end = 2.0
        for amp in (1.45, 2.9):
            tp = t_end + np.arange(1, 101) * 0.1
            tr = tp[-1] + np.arange(1, 301) * 1.0
            t_parts += [tp, tr]
            i_parts += [np.full(100, amp), np.zeros(300)]
            t_end = tr[-1]
        t = np.concatenate(t_parts)
        i = np.concatenate(i_parts)
        sim = simulate(params, t, i, 25.0, soc)
        dt = np.diff(t, prepend=t[0])
        ah = (1.0 - soc) * Q_AH + np.cumsum(i * dt) / 3600.0
        t_all.append(t + t0)
        i_all.append(i)
        v_all.append(sim.voltage_v)
        ah_all.append(ah)
        t0 += t[-1] + 3000.0
    n = sum(x.size for x in t_all)
    return CellRecord(
        name="synthetic-hppc",
        source=Path("synthetic-hppc.mat"),
        sha256="0" * 64,
        time_s=np.concatenate(t_all),
        current_a=np.concatenate(i_all),
        voltage_v=np.concatenate(v_all),
        temperature_c=np.full(n, 25.0),
        discharged_ah=np.concatenate(ah_all),
    )


def test_pulse_sets_found() -> None:
    rec = synthetic_hppc()
    sets = find_pulse_sets(rec)
    assert len(sets) == 3
    assert [len(s.pulses) for s in sets] == [2, 2, 2]
    assert sets[1].discharged_ah_before == pytest.approx(0.4 * Q_AH, abs=1e-3)
    assert all(p.complete() for s in sets for p in s.pulses)


def test_hppc_fit_recovers_parameters() -> None:
    rec = synthetic_hppc()
    ocv_table = Table2D(SOC, [25.0], OCV.reshape(-1, 1))
    fits = fit_hppc(rec, ocv_table, Q_AH, n_rc=2, max_current_a=6.0)
    assert all(f.ok for f in fits)
    for f in fits:
        assert f.rmse_v < 5e-4
        assert f.r0_ohm == pytest.approx(TRUE["r0"], rel=0.03)
        assert f.r_rc_ohm[0] == pytest.approx(TRUE["r1"], rel=0.05)
        assert f.tau_rc_s[0] == pytest.approx(TRUE["tau1"], rel=0.1)
        assert f.r_rc_ohm[1] + f.r_rc_ohm[0] == pytest.approx(TRUE["r1"] + TRUE["r2"], rel=0.05)
    assert [round(f.soc, 3) for f in fits] == [0.9, 0.6, 0.3]


def test_hppc_fit_rejects_bad_pulses() -> None:
    rec = synthetic_hppc(levels=(0.8,))
    noisy = CellRecord(
        **{
            **rec.__dict__,
            "voltage_v": rec.voltage_v + np.random.default_rng(1).normal(0, 0.05, len(rec)),
        }
    )
    ocv_table = Table2D(SOC, [25.0], OCV.reshape(-1, 1))
    fits = fit_hppc(noisy, ocv_table, Q_AH, n_rc=2, max_current_a=6.0, tau_per_temperature=False)
    assert not fits[0].ok and "residual RMSE" in fits[0].reason


def test_rests_fit_capacity_and_offset() -> None:
    rec = synthetic_hppc(levels=(1.0, 0.9, 0.75, 0.6, 0.45, 0.3, 0.15))
    sets = find_pulse_sets(rec)

    def ocv25(s: np.ndarray) -> np.ndarray:
        return np.asarray(np.interp(s, SOC, OCV))

    # The synthetic rests sit exactly on the OCV: Q is recovered, the offset is ~0.
    fit = fit_rests(sets, ocv25, 25.0, capacity_guess_ah=2.9)
    assert fit.capacity_ah == pytest.approx(Q_AH, rel=2e-3)
    assert abs(fit.offset_mean_v) < 2e-3
    assert fit.n_points == 6


def test_ocv_from_c20_normalises_each_branch() -> None:
    # Discharge of 3.0 Ah then a charge that stops early after 2.6 Ah; IR drop 5 mV each way.
    i_a = 0.15
    t_d = np.arange(0.0, 3.0 / i_a * 3600.0 + 1.0, 60.0)
    soc_d = 1.0 - i_a * t_d / 3600.0 / 3.0
    t_c = t_d[-1] + 3600.0 + np.arange(0.0, 2.6 / i_a * 3600.0 + 1.0, 60.0)
    soc_c = (t_c - t_c[0]) * i_a / 3600.0 / 2.6
    t = np.concatenate([t_d, t_c])
    v = np.concatenate([np.interp(soc_d, SOC, OCV) - 0.005, np.interp(soc_c, SOC, OCV) + 0.005])
    i = np.concatenate([np.full(t_d.size, i_a), np.full(t_c.size, -i_a)])
    rec = CellRecord(
        name="c20",
        source=Path("c20.mat"),
        sha256="0" * 64,
        time_s=t,
        current_a=i,
        voltage_v=v,
        temperature_c=np.full(t.size, 25.0),
    )
    curve = ocv_from_slow_cycle(rec)
    assert curve.discharge_ah == pytest.approx(3.0, rel=0.01)
    assert curve.charge_ah == pytest.approx(2.6, rel=0.01)
    assert np.max(np.abs(curve.ocv_v - np.interp(curve.soc, SOC, OCV))) < 2e-3


def write_csv(path: Path, header: list[str], rows: np.ndarray) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows.tolist())


def test_fit_battery_drive_route(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    params = cell()
    rng = np.random.default_rng(3)
    n = 6000
    t = np.arange(n) * 0.5  # tau1 = 3 s stays above the fit's 5-sample floor
    steps = rng.choice([0.0, 1.0, 3.0, 6.0, -2.0], size=n // 40)
    i = np.repeat(steps, 40)
    sim = simulate(params, t, i, 25.0, 0.95)
    drive = tmp_path / "drive.csv"
    write_csv(
        drive,
        ["time_s", "current_a", "voltage_v", "temperature_c", "soc"],
        np.column_stack([t, i, sim.voltage_v, np.full(n, 25.0), sim.soc]),
    )
    ocv_csv = tmp_path / "ocv.csv"
    write_csv(ocv_csv, ["soc", "ocv_v"], np.column_stack([SOC, OCV]))
    out = tmp_path / "fitted.json"
    argv = ["fit", "battery", "--drive", str(drive), "--ocv", str(ocv_csv)]
    code = main([*argv, "--capacity-ah", str(Q_AH), "--out", str(out), "--knots", "3"])
    assert code == 0, capsys.readouterr().err
    fitted = load_cell_parameters(out)
    prov = fitted.provenance
    assert prov["fit_residuals"]["voltage_rmse_mv"] < 1.0
    assert {f["role"] for f in prov["input_files"]} == {"drive record", "OCV(SoC)"}
    assert all(len(f["sha256"]) == 64 for f in prov["input_files"])
    assert "--drive" in prov["command"]
    check = simulate(fitted, t, i, 25.0, 0.95)
    assert float(np.sqrt(np.mean((check.voltage_v - sim.voltage_v) ** 2))) < 1e-3


def test_fit_battery_bad_input_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "p.json"
    ocv_csv = tmp_path / "ocv.csv"
    ocv_csv.write_text("soc,ocv_v\n0,3.0\n1,2.9\n")
    assert main(["fit", "battery", "--drive", str(ocv_csv), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "--ocv" in err and "\n" not in err
    args = ["fit", "battery", "--drive", str(tmp_path / "missing.csv"), "--ocv", str(ocv_csv)]
    assert main([*args, "--capacity-ah", "2.0", "--out", str(out)]) == 2
    assert "not found" in capsys.readouterr().err
    drive = tmp_path / "d.csv"
    drive.write_text("time_s,current_a,voltage_v,temperature_c\n0,1,3.5,25\n1,1,3.5,25\n")
    args = ["fit", "battery", "--drive", str(drive), "--ocv", str(ocv_csv)]
    assert main([*args, "--capacity-ah", "2.0", "--out", str(out)]) == 2
    assert "must not decrease" in capsys.readouterr().err
    assert main(["fit", "battery", "--out", str(tmp_path / "no" / "p.json")]) == 2
    assert "does not exist" in capsys.readouterr().err


# --------------------------------------------------------------------- shipped parameter files
@pytest.mark.parametrize("name", ["panasonic_18650pf_2rc.json", "panasonic_18650pf_1rc.json"])
def test_shipped_panasonic_files(name: str) -> None:
    path = REPO / "config" / "cells" / name
    params = load_cell_parameters(path)
    prov = params.provenance
    assert params.n_rc == (2 if "2rc" in name else 1)
    tests = {f["test"] for f in prov["input_files"]}
    assert tests == {"hppc", "c20_ocv_and_capacity"}  # never a drive cycle
    assert all(len(f["sha256"]) == 64 for f in prov["input_files"])
    assert len(prov["fit_residuals"]) == 5
    # Capacity falls with temperature/ageing and stays near the 2.9 Ah rating.
    q = params.capacity_ah.values
    assert np.all((q > 2.6) & (q < 3.0))
    # 10 s resistance at mid SoC rises as the cell gets colder.
    r = params.r0_ohm.values[8]
    assert np.all(np.diff(r) < 0.0)
    json.dumps(prov)
    # The tester's sampling skew, identified on the HPPC pulse edges (same value in both files:
    # always from the 2RC pulse fits), for this data set's records only.
    chain = prov["measurement_chain"]
    assert chain["dataset"] == "panasonic-18650pf"
    assert 0.02 < chain["current_delay_s"] < 0.06
    assert (
        chain["edge_residual_rmse_mohm"]["with_delay"]
        < chain["edge_residual_rmse_mohm"]["without_delay"]
    )


def test_shipped_files_share_one_measurement_chain() -> None:
    chains = [
        load_cell_parameters(REPO / "config" / "cells" / n).provenance["measurement_chain"]
        for n in ("panasonic_18650pf_2rc.json", "panasonic_18650pf_1rc.json")
    ]
    assert chains[0]["current_delay_s"] == chains[1]["current_delay_s"]


def test_real_ocv_branches_and_capacity() -> None:
    from sim_harness.datasets.registry import PANASONIC, default_data_dir, load_registry

    root = default_data_dir()
    if root is None or not (root / PANASONIC).is_dir():
        pytest.skip("../shared/data/panasonic-18650pf not present (set POWERCTL_DATA)")
    from sim_harness.datasets.loaders import load_record
    from sim_harness.identify.build import panasonic_inputs

    reg = load_registry(root)
    c20, hppc = panasonic_inputs(reg)
    curve = ocv_from_slow_cycle(load_record(reg.verify(c20), reg))
    assert curve.discharge_ah == pytest.approx(2.995, abs=0.01)  # dataset README
    assert curve.charge_ah == pytest.approx(2.614, abs=0.01)
    assert np.all(np.diff(curve.ocv_v) > 0.0)
    assert 3.6 < float(curve(0.5)) < 3.75
    warm = next(f for f in hppc if f.ambient_c == 25.0)
    rec = load_record(reg.verify(warm), reg)
    sets = find_pulse_sets(rec)
    assert len(sets) == 14
    rests = fit_rests(sets, curve, 25.0, 2.9)
    assert 2.8 < rests.capacity_ah < 2.9


# ------------------------------------------------------------- tester sampling skew (pulse edges)
@pytest.mark.parametrize("delay_s", [0.0, 0.035])
def test_current_delay_recovered_from_pulse_edges(delay_s: float) -> None:
    from sim_harness.datasets.measurement import delayed_current
    from sim_harness.identify.skew import edge_windows, fit_current_delay

    rec = synthetic_hppc(levels=(0.8, 0.5))
    # The "tester": the voltage responds to the current of delay_s earlier than logged. Each
    # level is simulated from its own start, as synthetic_hppc does.
    levels = []
    for soc, (a, b) in zip((0.8, 0.5), _level_bounds(rec), strict=True):
        t = rec.time_s[a:b]
        i = delayed_current(t, rec.current_a[a:b], delay_s)
        levels.append(simulate(cell(), t - t[0], i, 25.0, soc).voltage_v)
    skewed = CellRecord(**{**rec.__dict__, "voltage_v": np.concatenate(levels)})
    ocv_table = Table2D(SOC, [25.0], OCV.reshape(-1, 1))
    sets = find_pulse_sets(skewed)
    fits = fit_hppc(skewed, ocv_table, Q_AH, n_rc=2, max_current_a=6.0, sets=sets)
    windows = edge_windows(skewed, sets, fits, ocv_table, Q_AH)
    assert len(windows) == 4 and all(len(w.edges) == 2 for w in windows)
    fit = fit_current_delay({25.0: windows}, n_rc=2)
    assert fit.current_delay_s == pytest.approx(delay_s, abs=0.004)
    assert fit.edge_rmse_mohm_after <= fit.edge_rmse_mohm_before + 1e-9
    prov = fit.to_provenance("synthetic")
    assert prov["dataset"] == "synthetic" and prov["current_delay_s"] == round(
        fit.current_delay_s, 5
    )


def _level_bounds(rec: CellRecord) -> list[tuple[int, int]]:
    """Sample ranges of the SoC levels of ``synthetic_hppc`` (separated by 3000 s gaps)."""
    cut = np.flatnonzero(np.diff(rec.time_s) > 1000.0) + 1
    edges = [0, *cut.tolist(), rec.time_s.size]
    return list(itertools.pairwise(edges))
