"""No memory growth per control tick in steady state (tracemalloc).

Steady state: the controller drives a repeating 10 s stretch of the synthetic drive (the same
frames again and again on an advancing clock, so every input value recurs). 2000 ticks warm it up
(estimator ready, every lazily built table and cache in place), then tracemalloc traces 20000 more.
What is still allocated at the end must not have grown beyond a small constant — neither what
controller/ code allocated (innermost frame in ``controller/``) nor anything at all: a leak of one
object per tick would show as 20000 blocks. Compiled by mypyc (``make compile``), the hot path has
no Python frames of its own, so tracemalloc charges what it allocates to the Python frame that
called it (this file's driver loop): the "anywhere" count is the one that sees it then, and the
leak check uses it.

The car's configs run the EKF's unrolled path; the general path (three RC branches, or an
open-loop branch with its consider state) runs here too, on the 3-branch Panasonic file with a
slow branch, and on its own (``SocEkf.step``): the peak of what one step allocates stays below a
few objects (a list built per step, the general path's earlier form, is > 1 kB).
"""

from __future__ import annotations

import dataclasses
import gc
import tracemalloc
from typing import Any

import pytest

from controller._compiled import hot_path_is_compiled
from tests.conftest import REPO

WARMUP_TICKS = 2000
MEASURED_TICKS = 20000
PATTERN_S = 10.0
#: Net growth allowed over the whole measured run (one-off lazy allocations, int churn).
MAX_NET_BLOCKS = 100
MAX_NET_BYTES = 16 * 1024
_CONTROLLER = [tracemalloc.Filter(True, "*/controller/*")]
#: the 3-branch cell file with a slow (open-loop) branch: the EKF's general path
GENERAL_CELL = REPO / "config" / "cells" / "panasonic_18650pf_diagnosed.json"
#: Peak of what one EKF step allocates beyond what it keeps [B]: a few transient objects
#: (boxed floats at the compiled code's edges); a list or a copy of P per step is well above it.
MAX_STEP_PEAK_BYTES = 400


def _general_path(settings: Any, **ekf: float) -> Any:
    """``settings`` with the 3-branch cell file and the given ``[ekf]`` keys."""
    return dataclasses.replace(
        settings, battery=dataclasses.replace(settings.battery, cell_params=str(GENERAL_CELL)),
        ekf=dataclasses.replace(settings.ekf, **ekf))


@pytest.fixture(scope="module")
def pattern(et17_settings: Any) -> list[list[Any]]:
    from sim_harness.bench.loop_body import tick_frames

    return tick_frames(et17_settings, PATTERN_S)


class _Driver:
    """Feeds the repeating pattern to a controller, tick after tick."""

    def __init__(self, settings: Any, db: Any, ticks: list[list[Any]]) -> None:
        from controller.runtime.controller import Controller

        self.controller = Controller(settings, db)
        self.step = self.controller.step
        self.ticks = ticks
        self.t0 = ticks[0][0].timestamp
        self.period = settings.loop.period_s
        self.k = 0
        self.sent = 0

    def run(self, n: int) -> None:
        c, step, ticks, n_pat = self.controller, self.step, self.ticks, len(self.ticks)
        for k in range(self.k, self.k + n):
            t = self.t0 + k * self.period
            for m in ticks[k % n_pat]:
                c.receive(m, t)
            self.sent += len(step(t))
        self.k += n


def _growth(a: tracemalloc.Snapshot, b: tracemalloc.Snapshot,
            filters: list[tracemalloc.Filter] | None) -> tuple[int, int, list[str]]:
    if filters:
        a, b = a.filter_traces(filters), b.filter_traces(filters)
    stats = b.compare_to(a, "lineno")
    worst = [f"{s.size_diff:+d} B {s.count_diff:+d} blocks at {s.traceback}"
             for s in sorted(stats, key=lambda s: -s.count_diff)[:5] if s.count_diff > 0]
    return sum(s.count_diff for s in stats), sum(s.size_diff for s in stats), worst


def _traced_run(driver: _Driver, n: int) -> tuple[tracemalloc.Snapshot, tracemalloc.Snapshot]:
    gc.collect()
    tracemalloc.start(1)
    try:
        before = tracemalloc.take_snapshot()
        driver.run(n)
        gc.collect()
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    own = [tracemalloc.Filter(False, tracemalloc.__file__)]
    return before.filter_traces(own), after.filter_traces(own)


@pytest.mark.parametrize("ekf", [None, {"initial_slow_sigma_v": 0.03,
                                       "model_error_bias_tau_s": 30.0,
                                       "model_error_noise_scale": 2.0}],
                         ids=["shipped", "3-branch-consider-bias"])
def test_no_memory_growth_per_tick(et17_settings: Any, et17_db: Any,
                                   pattern: list[list[Any]], ekf: dict[str, float] | None) -> None:
    settings = et17_settings if ekf is None else _general_path(et17_settings, **ekf)
    driver = _Driver(settings, et17_db, pattern)
    driver.run(WARMUP_TICKS)
    assert driver.controller.battery.ready, "the estimator should be ready after the warm-up"
    filt = driver.controller.battery.ekf
    assert filt is not None and filt._generic == (ekf is not None)
    before, after = _traced_run(driver, MEASURED_TICKS)
    assert driver.controller.counters.ticks == WARMUP_TICKS + MEASURED_TICKS
    assert driver.sent >= WARMUP_TICKS + MEASURED_TICKS
    blocks, size, worst = _growth(before, after, _CONTROLLER)
    assert blocks <= MAX_NET_BLOCKS and size <= MAX_NET_BYTES, (
        f"controller/ code: net growth over {MEASURED_TICKS} ticks: {blocks} blocks, {size} B;"
        f" most: {worst}")
    blocks, size, worst = _growth(before, after, None)
    assert blocks <= 2 * MAX_NET_BLOCKS and size <= 2 * MAX_NET_BYTES, (
        f"anywhere: net growth over {MEASURED_TICKS} ticks: {blocks} blocks, {size} B;"
        f" most: {worst}")


def test_growth_check_detects_a_leak(et17_settings: Any, et17_db: Any,
                                     pattern: list[list[Any]]) -> None:
    """The measurement itself can fail: one object per tick kept from controller code is caught."""
    driver = _Driver(et17_settings, et17_db, pattern)
    driver.run(200)
    kept: list[object] = []
    sm = driver.controller.signal_map
    original = driver.step

    def leaky_step(now_s: float) -> Any:
        kept.append(sm.stale_messages(now_s))  # a list allocated inside controller/ code
        return original(now_s)

    driver.step = leaky_step
    before, after = _traced_run(driver, 2000)
    blocks, _, _ = _growth(before, after, None if hot_path_is_compiled() else _CONTROLLER)
    assert len(kept) == 2000
    assert blocks >= 1000, f"a leak of one object per tick went unseen ({blocks} blocks)"


@pytest.mark.parametrize("ekf", [None, {}, {"slow_branch_tau_s": 1e6},
                                 {"initial_slow_sigma_v": 0.03},
                                 {"initial_slow_sigma_v": 0.03, "model_error_bias_tau_s": 30.0,
                                  "model_error_noise_scale": 2.0}],
                         ids=["unrolled", "3-branch-slow", "3-branch", "consider",
                              "consider-bias"])
def test_an_ekf_step_allocates_no_container(et17_settings: Any,
                                            ekf: dict[str, float] | None) -> None:
    """The peak of what one ``SocEkf.step`` allocates and frees again (tracemalloc, every step
    of a drive with skipped samples) stays below a few objects, on every path of the filter."""
    if not hot_path_is_compiled():
        pytest.skip("interpreted build: every float result is a new object whose allocation "
                    "depends on the float free list, so the peak measures arithmetic, not "
                    "containers; the suite's compiled pass runs this check")
    from controller.battery import EkfSettings, SocEkf, load_cell_parameters
    from sim_harness.bench.battery_models import drive_profile

    e = et17_settings.ekf if ekf is None else _general_path(et17_settings, **ekf).ekf
    cell = load_cell_parameters(REPO / "config" / "cells" / "molicel_p50b.json"
                                if ekf is None else GENERAL_CELL)
    filt = SocEkf(cell, EkfSettings(
        soc_process_noise=e.soc_process_noise, rc_process_noise_v=e.rc_process_noise_v,
        voltage_noise_v=e.voltage_noise_v, initial_soc_sigma=e.initial_soc_sigma,
        initial_rc_sigma_v=e.initial_rc_sigma_v, slow_branch_tau_s=e.slow_branch_tau_s,
        model_error_noise_scale=e.model_error_noise_scale,
        model_error_bias_tau_s=e.model_error_bias_tau_s,
        initial_slow_sigma_v=e.initial_slow_sigma_v), 0.8)
    assert filt._generic == (ekf is not None)
    current, temp, _ = drive_profile(cell, 1500, 0.1, seed=5)
    step = filt.step
    for k in range(500):  # warm-up: every table lookup and cache in place
        step(current[k], 3.9 - 0.02 * current[k], temp[k], 0.1, k % 5 != 0)
    gc.collect()
    worst = 0
    tracemalloc.start(1)
    try:
        for k in range(500, 1500):
            tracemalloc.reset_peak()
            step(current[k], 3.9 - 0.02 * current[k], temp[k], 0.1, k % 5 != 0)
            held, peak = tracemalloc.get_traced_memory()
            worst = max(worst, peak - held)  # freed again within the step (kept: the test above)
    finally:
        tracemalloc.stop()
    assert filt.n_updates > 0 and filt.n_skipped > 0
    assert worst <= MAX_STEP_PEAK_BYTES, f"one EKF step allocated up to {worst} B at its peak"
