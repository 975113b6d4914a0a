"""powerctl report: the section registry, every section on its quick subset, missing data (the
section says so, one line; exit 2 only when nothing ran), one-line errors, and atomic output (an
interrupted run leaves the previous report in place)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from controller.cli import main
from sim_harness.report import publish
from sim_harness.report.context import ReportContext
from sim_harness.report.sections import SECTIONS, Section
from tests.conftest import REPO, shared_dir

DATA = shared_dir("data")
#: sections that read the measured data sets (the others generate their own records)
NEEDS = {"battery": ("panasonic-18650pf",), "limits": ("panasonic-18650pf",),
         "vehicle": ("bmw-i3-real-driving",),
         "diagnose": ("panasonic-18650pf", "bmw-i3-real-driving")}
IMAGE = re.compile(r"!\[[^\]]*\]\(([^)]+)\)")


def _report(tmp: Path, *args: str) -> int:
    return main(["report", "--out", str(tmp), "--quick", "-q", "--jobs", "1", *args])


def _one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err, err
    assert len(lines) == 1, err
    return lines[0]


def test_registry_names_every_section_once_and_each_loads() -> None:
    assert list(SECTIONS) == ["battery", "limits", "vehicle", "thermal", "diagnose",
                              "performance"]
    for name, section in SECTIONS.items():
        assert section.name == name and section.title
        assert callable(section.load()), name
    modules = {p.stem for p in (REPO / "sim_harness" / "report").glob("*.py")}
    assert set(SECTIONS) <= modules  # one module per section


@pytest.mark.parametrize("name", list(SECTIONS))
def test_section_quick_run_writes_its_report(name: str, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    missing = [d for d in NEEDS.get(name, ()) if not (DATA / d).is_dir()]
    if missing:
        pytest.skip(f"needs the {', '.join(missing)} data set(s) in ../shared/data")
    assert _report(tmp_path, "--only", name) == 0, capsys.readouterr().err
    text = (tmp_path / f"{name}.md").read_text(encoding="utf-8")
    assert text.startswith(f"# {SECTIONS[name].title}\n")
    assert f"`powerctl report --out DIR --only {name} --quick`" in text
    assert "cores" in text and "Python 3." in text and "**Not run:**" not in text
    # no machine paths, dates or commit hashes in a generated report
    for forbidden in (str(REPO), str(tmp_path), "/" + "tmp/", "/" + "work/", "started_utc",
                      "code: "):
        assert forbidden not in text, forbidden
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b", text), "a date in the report"
    figures = IMAGE.findall(text)
    assert figures, "a report shows its figures"
    for rel in figures:
        assert rel.startswith(f"{name}/") and (tmp_path / rel).is_file(), rel
    on_disk = {str(p.relative_to(tmp_path)) for p in (tmp_path / name).rglob("*.png")}
    assert on_disk == set(figures), "every figure written is shown, and only those"
    if name in NEEDS:
        rows = re.findall(r"^\| (\S[^|]*) \| `([0-9a-f]{64})` \|$", text, flags=re.M)
        assert rows and all(r[0].split("/")[0] in NEEDS[name] for r in rows), rows
    assert list(tmp_path.glob(".*")) == [], "staging folders left behind"


def test_missing_data_is_said_in_the_file_and_on_one_line(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    empty = tmp_path / "no-data"
    empty.mkdir()
    out = tmp_path / "reports"
    code = _report(out, "--only", "battery", "--data-dir", str(empty))
    line = _one_line(capsys.readouterr().err)
    assert code == 2  # nothing could run
    assert line.startswith("powerctl report: battery: not run — ") and "panasonic" in line
    assert "**Not run:**" in (out / "battery.md").read_text(encoding="utf-8")
    assert not (out / "battery").exists()
    # one section without its data and one that needs none: exit 0, the line names the first
    code = _report(out, "--only", "vehicle", "thermal", "--data-dir", str(empty))
    line = _one_line(capsys.readouterr().err)
    assert code == 0
    assert line.startswith("powerctl report: vehicle: not run — ") and "bmw-i3" in line
    assert "**Not run:**" not in (out / "thermal.md").read_text(encoding="utf-8")


@pytest.mark.parametrize(("argv", "fragment"), [
    (["--only", "nosuch"], "--only"),
    (["--jobs", "0"], "--jobs"),
])
def test_bad_arguments_are_one_line_exit_2(argv: list[str], fragment: str, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert _report(tmp_path / "r", *argv) == 2
    assert fragment in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "r").exists()


def _interrupted(ctx: ReportContext) -> None:
    """A section that writes a figure and part of its text, then is interrupted (Ctrl-C)."""
    (ctx.figures / "new.png").write_bytes(b"not a finished figure")
    ctx.text("half a report")
    raise KeyboardInterrupt


def test_an_interrupted_run_leaves_the_previous_report(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "reports"
    assert _report(out, "--only", "thermal") == 0
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert out / "thermal.md" in before and len(before) > 1
    monkeypatch.setitem(SECTIONS, "thermal",
                        Section("thermal", "interrupted", f"{__name__}:_interrupted"))
    assert _report(out, "--only", "thermal") == 130
    assert _one_line(capsys.readouterr().err) == "powerctl: interrupted"
    after = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    assert not publish.staging_dir(out, "thermal").exists()
