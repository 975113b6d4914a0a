"""``powerctl diagnose refit`` and the split file it reads: the file's checks (one line each), the
shipped split on the Panasonic data, and the whole route on a tiny registered data set (the loop,
the margin on FIT only, the provenance, the before/after scores on SCORE only)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from controller.battery.ecm import simulate
from controller.battery.params import load_cell_parameters
from controller.cli import main
from controller.errors import ConfigError, DataError
from sim_harness.datasets.registry import PANASONIC, load_registry
from sim_harness.datasets.split import load_split, resolve
from tests.cli_fixtures import write_cell_mat
from tests.conftest import REPO

SHIPPED_SPLIT = REPO / "config" / "splits" / "panasonic_18650pf.toml"
BASE = REPO / "config" / "cells" / "panasonic_18650pf_2rc.json"
DATA = REPO.parent / "shared" / "data"
GOOD = f"""format_version = 1
dataset = "{PANASONIC}"
base_params = "{BASE}"

[[ambient]]
temperature_c = 25
fit = ["Cycle_1", "Cycle_2"]
choose = ["LA92"]
score = ["US06"]
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "split.toml"
    p.write_text(text, encoding="utf-8")
    return p


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (lambda s: s.replace("format_version = 1", "format_version = 2"), "format_version"),
        (lambda s: s.replace('dataset = ', 'datasett = '), "unknown key 'datasett'"),
        (lambda s: s.replace('score = ["US06"]', ""), "missing key 'ambient[0].score'"),
        (lambda s: s.replace('score = ["US06"]', "score = []"), "role 'score' is empty"),
        (lambda s: s.replace('score = ["US06"]', 'score = ["LA92"]'),
         "cycle 'LA92' is in 'choose' and 'score'"),
        (lambda s: s.replace('fit = ["Cycle_1", "Cycle_2"]', 'fit = "Cycle_1"'),
         "must be an array of string"),
        (lambda s: s + s[s.index("[[ambient]]"):], "ambient 25 °C is listed twice"),
        (lambda s: s.replace("temperature_c = 25", "temperature_c = 400"), "must be <= 80"),
        (lambda s: s.replace(str(BASE), "no_such_cell.json"), "key 'base_params'"),
        (lambda s: s.replace("[[ambient]]", "[[ambient"), "not valid TOML"),
        (lambda s: s[:s.index("[[ambient]]")], "missing key 'ambient'"),
    ],
)
def test_bad_split_is_one_line(tmp_path: Path, edit: object, fragment: str,
                               capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, edit(GOOD))  # type: ignore[operator]
    with pytest.raises(ConfigError) as err:
        load_split(path)
    assert fragment in str(err.value) and "\n" not in str(err.value)
    assert str(path) in str(err.value)
    code = main(["diagnose", "refit", "--split", str(path), "--out", str(tmp_path / "out")])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and fragment in lines[0]


def test_base_params_relative_to_the_split_file() -> None:
    split = load_split(SHIPPED_SPLIT)
    assert split.base_params_path() == BASE.resolve()
    assert [a.temperature_c for a in split.ambient] == [25.0, 10.0, 0.0, -10.0, -20.0]


@pytest.mark.skipif(not (DATA / PANASONIC / "MANIFEST.csv").is_file(),
                    reason="needs the Panasonic data set (../shared/data)")
def test_shipped_split_resolves_and_chooses_on_the_knee() -> None:
    from sim_harness.datasets.loaders import load_record

    registry = load_registry(DATA)
    resolved = resolve(load_split(SHIPPED_SPLIT), registry)
    counts = {role: len(v) for role, v in resolved.records.items()}
    assert counts == {"fit": 10, "choose": 6, "score": 23}
    names = [n for role in resolved.records for n in resolved.names(role)]
    assert len(set(names)) == len(names)  # no record in two roles
    assert not any("holdout" in n or "Cycle_3" in n or "LA92_NN" in n for n in names)
    # CHOOSE holds the end-of-discharge knee at 25 °C: a record that spends a minute or more
    # below 3.0 V before the tester's cut-off
    below = []
    for e in resolved.records["choose"]:
        if e.ambient_c == 25.0:
            rec = load_record(registry.path_of(e))
            dt = np.diff(rec.time_s, prepend=rec.time_s[0])
            below.append(float(np.sum(dt[rec.voltage_v < 3.0])))
    assert max(below) >= 60.0, below


def test_unknown_cycle_names_what_is_there(tmp_path: Path) -> None:
    root = _dataset(tmp_path / "data", ("Cycle_1", "Cycle_2", "LA92", "US06"))
    split = load_split(_write(tmp_path, GOOD.replace('score = ["US06"]', 'score = ["NN"]')))
    with pytest.raises(DataError) as err:
        resolve(split, load_registry(root))
    msg = str(err.value)
    assert "score cycle 'NN' at 25 °C" in msg and "there: Cycle_1, Cycle_2, LA92, US06" in msg
    assert "\n" not in msg


def _dataset(root: Path, cycles: tuple[str, ...]) -> Path:
    """``root/panasonic-18650pf``: one short drive cycle per name at 25 °C (0.1 s, from a full
    charge, the 2RC model's own voltage plus a current-dependent error the model lacks) and
    its manifest."""
    params = load_cell_parameters(BASE)
    folder = root / PANASONIC / "25degC" / "drive_cycles"
    folder.mkdir(parents=True)
    rows = []
    for j, cycle in enumerate(cycles):
        rng = np.random.default_rng(j)
        t = np.arange(0.0, 900.0, 0.1)
        levels = rng.uniform(-1.0, 6.0, size=int(t[-1] // 20) + 1)
        i = levels[(t // 20).astype(int)]
        sim = simulate(params, t, i, 25.0, 1.0)
        v = sim.voltage_v - 0.004 * np.maximum(i, 0.0) + rng.normal(0.0, 0.002, t.size)

        class Rec:
            time_s, current_a, voltage_v, temperature_c = t, i, v, np.full(t.size, 25.0)

        rel = f"25degC/drive_cycles/t{j}_25degC_{cycle}_Pan18650PF.mat"
        path = write_cell_mat(root / PANASONIC / rel, Rec)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        rows.append(f"{rel},25,chamber,drive_cycles,{path.stat().st_size},{digest},{rel}\n")
    (root / PANASONIC / "MANIFEST.csv").write_text(
        "path,ambient_degC,ambient,test,bytes,sha256,original_path\n" + "".join(rows))
    return root


def test_route_on_a_tiny_data_set(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = _dataset(tmp_path / "data", ("Cycle_1", "Cycle_2", "LA92", "US06"))
    split_path = _write(tmp_path, GOOD)
    out = tmp_path / "out"
    code = main(["diagnose", "refit", "--split", str(split_path), "--out", str(out),
                 "--data-dir", str(root), "--fit-period-s", "2", "--max-steps", "1",
                 "--jobs", "1", "--choose-by", "per-record", "--quiet"])
    printed = capsys.readouterr().out
    assert code == 0, printed
    registry = load_registry(root)
    sha = {f"{e.dataset}/{e.path}": e.sha256 for e in registry.files}
    by_cycle = {n.split("_25degC_")[1].split("_")[0]: n for n in sha}
    split_sha = hashlib.sha256(split_path.read_bytes()).hexdigest()

    cell = load_cell_parameters(out / "panasonic_18650pf_diagnosed.json")
    assert cell.name == "panasonic_18650pf_diagnosed"
    prov = cell.provenance
    assert prov["split"] == {"file": "split.toml", "sha256": split_sha}
    fit = {n: sha[n] for n in sha if "Cycle_" in n}
    assert prov["calibration_records"] == fit
    assert prov["validation_records"] == {by_cycle["LA92"]: sha[by_cycle["LA92"]]}
    assert prov["score_records"] == {by_cycle["US06"]: sha[by_cycle["US06"]]}
    assert prov["base_params"] == BASE.name
    assert prov["choose_by"] == "per-record"
    assert json.loads((out / "diagnose.json").read_text())["choose_by"] == "per-record"
    assert prov["base_params_sha256"] == hashlib.sha256(BASE.read_bytes()).hexdigest()
    assert prov["measurement_chain"]["inherited_from"] == BASE.name
    # no machine path anywhere in the file (the block CSVs the loop read are not named)
    text = (out / "panasonic_18650pf_diagnosed.json").read_text()
    assert str(tmp_path) not in text and "calibration_file" not in text
    # the margin: calibrated on the FIT records only
    margin = cell.voltage_margin
    assert margin is not None and margin.kind == "calibrated"
    assert {r["name"]: r["sha256"] for r in margin.provenance["calibration_records"]} == fit

    result = json.loads((out / "refit.json").read_text())
    assert result["split"]["score"] == [by_cycle["US06"]]
    assert result["before"]["params"] == "panasonic_18650pf_diagnosed.json"
    (row,) = result["score"]
    assert row["temperature_c"] == 25.0
    for side in ("before", "after"):
        fig = row[side]
        assert fig["n_files"] == 1  # SCORE only
        assert fig["open_loop_rmse_mv"]["mean"] > 0.0
        assert set(fig["limits"]) == {"2", "10", "30"}
        assert 0.0 <= fig["limits"]["10"]["coverage_pct"] <= 100.0
    for name in ("score_battery_after.json", "score_limits_after.json"):
        scored = json.loads((out / name).read_text())
        assert [f["file"] for f in scored["files"]] == [Path(by_cycle["US06"]).name]
    assert "score records only" in printed and "after" in printed
