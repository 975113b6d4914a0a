"""``powerctl resim --engine dask``: the same bytes as a sequential run on a local cluster of 1 and
2 workers and on a scheduler and worker started separately (``dask scheduler`` + ``dask worker``
on loopback), and a failing log reported without stopping the others."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("distributed", reason="Dask distributed is in the 'resim' and 'dev' extras")

from sim_harness.resim.engine import DaskEngine, LocalEngine
from sim_harness.resim.run import Request, run_resim
from tests.conftest import CONFIG_ET17
from tests.test_resim import tree, write_config, write_logs


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("resim_dask")
    logs = write_logs(root, 4, 15.0)
    (logs / "corrupt.log").write_text("(1000.000000) can0 301#0102 R\n(1000.01) can0 zz\n")
    aged = write_config(root, "aged.toml", "aged_cell.json", 1.3)
    request = Request(logs=[str(logs)], config=str(aged), against=str(CONFIG_ET17),
                      out=root / "local", fail_if=("DischargePowerLimit.max_abs_kw > 0.5",))
    sequential = run_resim(request, LocalEngine())
    return {"root": root, "request": request, "sequential": sequential}


def _run_on(engine: DaskEngine, setup: dict[str, Any], name: str) -> Any:
    request: Request = setup["request"]
    out = setup["root"] / name
    try:
        run = run_resim(Request(logs=request.logs, config=request.config, against=request.against,
                                out=out, fail_if=request.fail_if), engine)
    finally:
        engine.close()
    return run, out


@pytest.mark.parametrize("workers", [1, 2])
def test_local_cluster_gives_the_same_bytes(setup: dict[str, Any], workers: int) -> None:
    engine = DaskEngine(workers=workers)
    assert engine.describe()["workers"] == workers
    run, out = _run_on(engine, setup, f"dask{workers}")
    assert tree(out) == tree(setup["root"] / "local")
    assert run.exit_code == setup["sequential"].exit_code == 1
    statuses = {Path(r["log"]).name: r["status"] for r in run.results}
    assert statuses["corrupt.log"] == "failed"
    assert [statuses[f"drive{i}.log"] for i in range(4)] == ["ok"] * 4
    timing = json.loads((out / "timing.json").read_text())
    assert timing["engine"] == "dask" and timing["workers"] == workers
    seen = {p["worker"] for p in timing["per_log"]}
    assert 1 <= len(seen) <= workers and all(w.startswith("tcp://") for w in seen)


def _wait_for(path: Path, proc: subprocess.Popen[bytes], timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.is_file():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise AssertionError(f"{path.name} did not appear (exit {proc.poll()})")
        time.sleep(0.2)


def test_separately_started_scheduler_and_worker(setup: dict[str, Any]) -> None:
    root: Path = setup["root"]
    sched_file = root / "scheduler.json"
    env = dict(os.environ)
    common = ["--no-dashboard"]
    scheduler = subprocess.Popen(
        [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
         "--scheduler-file", str(sched_file), *common],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, env=env)
    worker: subprocess.Popen[bytes] | None = None
    try:
        _wait_for(sched_file, scheduler)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = subprocess.Popen(
            [sys.executable, "-m", "dask", "worker", "--scheduler-file", str(sched_file),
             "--host", "127.0.0.1", "--nworkers", "1", "--nthreads", "1", *common],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
            env=env)
        engine = DaskEngine(scheduler=address)
        assert engine.describe()["scheduler"] == address
        run, out = _run_on(engine, setup, "scheduler")
        assert tree(out) == tree(root / "local")
        assert run.exit_code == 1
    finally:
        for proc in (worker, scheduler):  # the worker first: it leaves the scheduler cleanly
            if proc is not None:
                proc.terminate()
                try:
                    proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=10)


def test_no_scheduler_is_a_one_line_error(monkeypatch: pytest.MonkeyPatch) -> None:
    from controller.errors import InputError
    from sim_harness.resim import engine as engine_module

    monkeypatch.setattr(engine_module, "CONNECT_TIMEOUT_S", 2.0)
    with pytest.raises(InputError, match=r"--scheduler tcp://127\.0\.0\.1:9: cannot connect"):
        DaskEngine(scheduler="tcp://127.0.0.1:9")
