"""Data-set registry and loaders: manifests, sha256 checks, .mat/CSV loading, one-line errors."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from controller.errors import DataError
from sim_harness.datasets import (
    DATA_ENV,
    PANASONIC,
    load_csv_record,
    load_panasonic_mat,
    load_record,
    load_registry,
    resolve_data_dir,
)
from sim_harness.datasets.registry import default_data_dir

MANIFEST_HEADER = "path,ambient_degC,ambient,test,bytes,sha256,original_path\n"


def write_mat(path: Path, n: int = 50, current_sign: float = -1.0) -> None:
    """A tiny Panasonic-style struct ``meas`` (discharge negative when current_sign < 0)."""
    t = np.arange(n) * 0.1
    meas = {
        "Time": t.reshape(-1, 1),
        "Voltage": np.linspace(4.1, 4.0, n).reshape(-1, 1),
        "Current": (current_sign * 1.5 * np.ones(n)).reshape(-1, 1),
        "Ah": (current_sign * 1.5 * t / 3600).reshape(-1, 1),
        "Battery_Temp_degC": np.full((n, 1), 25.0),
        "Chamber_Temp_degC": np.full((n, 1), 25, dtype=np.uint8),
    }
    scipy.io.savemat(str(path), {"meas": meas})


def make_dataset(root: Path, corrupt_sha: bool = False) -> Path:
    """``root/panasonic-18650pf`` with one .mat file and its manifest."""
    folder = root / PANASONIC / "25degC" / "drive_cycles"
    folder.mkdir(parents=True)
    mat = folder / "tiny_US06.mat"
    write_mat(mat)
    digest = hashlib.sha256(mat.read_bytes()).hexdigest()
    if corrupt_sha:
        digest = "0" * 64
    rel = "25degC/drive_cycles/tiny_US06.mat"
    (root / PANASONIC / "MANIFEST.csv").write_text(
        MANIFEST_HEADER + f"{rel},25,chamber,drive_cycles,{mat.stat().st_size},{digest},{rel}\n"
    )
    return mat


def test_registry_reads_manifest_and_verifies(tmp_path: Path) -> None:
    mat = make_dataset(tmp_path)
    reg = load_registry(tmp_path)
    assert len(reg.files) == 1
    entry = reg.one(test="drive_cycles", ambient_c=25.0)
    assert entry.name == "tiny_US06"
    assert reg.verify(entry) == mat
    assert reg.lookup(mat) == entry
    assert reg.lookup(tmp_path / "other.mat") is None
    rec = load_record(mat, reg)
    assert rec.ambient_c == 25.0


def test_checksum_mismatch_names_the_file(tmp_path: Path) -> None:
    mat = make_dataset(tmp_path, corrupt_sha=True)
    reg = load_registry(tmp_path)
    with pytest.raises(DataError) as err:
        load_record(mat, reg)
    msg = str(err.value)
    assert "checksum mismatch" in msg and "tiny_US06.mat" in msg and "\n" not in msg


def test_holdout_is_never_registered(tmp_path: Path) -> None:
    make_dataset(tmp_path)
    hold = tmp_path / "holdout" / "x"
    hold.mkdir(parents=True)
    (tmp_path / "holdout" / "MANIFEST.csv").write_text(MANIFEST_HEADER + "a,25,chamber,t,1,ab,a\n")
    reg = load_registry(tmp_path)
    assert all(f.dataset != "holdout" for f in reg.files)


def test_bad_manifest_is_one_line(tmp_path: Path) -> None:
    (tmp_path / PANASONIC).mkdir()
    (tmp_path / PANASONIC / "MANIFEST.csv").write_text("path,sha256\nx,y\n")
    with pytest.raises(DataError, match="missing column"):
        load_registry(tmp_path)
    (tmp_path / PANASONIC / "MANIFEST.csv").write_text(
        MANIFEST_HEADER + "a,warm,chamber,t,1,ab,a\n"
    )
    with pytest.raises(DataError, match="line 2"):
        load_registry(tmp_path)


def test_data_dir_resolution(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(DATA_ENV, str(tmp_path))
    assert default_data_dir() == tmp_path
    assert resolve_data_dir(None) == tmp_path
    with pytest.raises(DataError, match="does not exist"):
        resolve_data_dir(tmp_path / "nope")


def test_mat_loader_flips_current_sign(tmp_path: Path) -> None:
    path = tmp_path / "a.mat"
    write_mat(path, current_sign=-1.0)
    rec = load_panasonic_mat(path)
    assert np.all(rec.current_a > 0.0)  # discharge positive inside the project
    assert rec.discharged_ah is not None and rec.discharged_ah[-1] > 0.0
    assert rec.time_s[0] == 0.0 and len(rec) == 50


def test_mat_loader_errors(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="not found"):
        load_panasonic_mat(tmp_path / "missing.mat")
    junk = tmp_path / "junk.mat"
    junk.write_bytes(b"this is not a mat file at all" * 10)
    with pytest.raises(DataError) as err:
        load_panasonic_mat(junk)
    assert "junk.mat" in str(err.value) and "\n" not in str(err.value)
    other = tmp_path / "other.mat"
    scipy.io.savemat(str(other), {"x": np.ones(3)})
    with pytest.raises(DataError, match="no struct 'meas'"):
        load_panasonic_mat(other)
    nofield = tmp_path / "nofield.mat"
    scipy.io.savemat(str(nofield), {"meas": {"Time": np.arange(3.0)}})
    with pytest.raises(DataError, match="no field 'Battery_Temp_degC'"):
        load_panasonic_mat(nofield)


def test_csv_loader(tmp_path: Path) -> None:
    p = tmp_path / "drive.csv"
    p.write_text(
        "time_s,current_a,voltage_v,temperature_c,soc\n"
        "10,1.0,4.0,25,0.9\n10.1,2.0,3.9,25,0.89\n10.2,-1.0,4.1,25.5,0.89\n"
    )
    rec = load_csv_record(p)
    assert rec.time_s.tolist() == pytest.approx([0.0, 0.1, 0.2])
    assert rec.current_a.tolist() == [1.0, 2.0, -1.0]  # discharge positive: kept as is
    assert rec.soc is not None and rec.soc[0] == 0.9
    assert load_record(p).name == "drive"


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("time_s,current_a,voltage_v\n0,1,4\n1,1,4\n", "missing column(s) temperature_c"),
        ("time_s,current_a,voltage_v,temperature_c\n0,1,4,25\n1,x,4,25\n", "line 3"),
        ("time_s,current_a,voltage_v,temperature_c\n0,1,4,25\n", "fewer than 2"),
        ("time_s,current_a,voltage_v,temperature_c\n1,1,4,25\n0,1,4,25\n", "backwards"),
        ("time_s,current_a,voltage_v,temperature_c,soc\n0,1,4,25,90\n1,1,4,25,89\n", "fraction"),
        ("time_s,current_a,voltage_v,temperature_c\n0,1,4,25\n1,nan,4,25\n", "non-finite"),
    ],
)
def test_csv_loader_errors(tmp_path: Path, text: str, expected: str) -> None:
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(DataError) as err:
        load_csv_record(p)
    assert expected in str(err.value) and "\n" not in str(err.value)


def test_unsupported_suffix(tmp_path: Path) -> None:
    p = tmp_path / "x.xlsx"
    p.write_bytes(b"")
    with pytest.raises(DataError, match="unsupported"):
        load_record(p)


def test_real_manifest_matches_files() -> None:
    """The shipped manifest lists every Panasonic file; a few spot checks of the sha256."""
    root = default_data_dir()
    if root is None or not (root / PANASONIC / "MANIFEST.csv").is_file():
        pytest.skip("../shared/data/panasonic-18650pf not present (set POWERCTL_DATA)")
    reg = load_registry(root)
    files = reg.select(dataset=PANASONIC)
    assert len(files) >= 150
    hppc = [f for f in files if f.test == "hppc" and "HPPC" in f.name.upper()]
    assert sorted(f.ambient_c for f in hppc) == [-20.0, -10.0, 0.0, 10.0, 25.0]
    for f in hppc[:2]:
        assert reg.verify(f).is_file()


def test_drive_cycle_names() -> None:
    from sim_harness.datasets.registry import drive_cycle_name

    assert drive_cycle_name("03-20-17_05.56 25degC_HWFTa_Pan18650PF") == "HWFTa"
    assert drive_cycle_name("06-01-17_10.36 10degC_HWFET_Pan18650PF") == "HWFET"
    assert drive_cycle_name("x 25degC_Cycle_3_Pan18650PF") == "Cycle_3"
    assert drive_cycle_name("some_other_record") == "some_other_record"
