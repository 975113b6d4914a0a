"""PNG plots of the residual before and after each step: against time and against the regressor
the step's evidence names (issue 7 §Report)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from controller.cli_contract import atomic_path
from controller.errors import InputError
from sim_harness.diagnose.core import LoopResult, Problem, Step


def residual_plots(problem: Problem, result: LoopResult, folder: Path) -> list[str]:
    """Write one PNG per step (and one for the baseline when no step); return the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--plots {folder}: cannot create folder ({exc.strerror})") from None
    u, k = problem.unit, problem.scale
    dt = problem.sample_period_s()
    written: list[str] = []
    before = result.baseline_residual
    fitted: Any = result.baseline
    items: list[Step | None] = list(result.steps) if result.steps else [None]
    for n, step in enumerate(items):
        fig, axes = plt.subplots(1, 2, figsize=(12, 4))
        t = np.arange(before.size) * dt
        axes[0].plot(t, before * k, lw=0.6, label="before")
        if step is not None:
            axes[0].plot(t, step.residual_after * k, lw=0.6, label=f"after + {step.effect}")
            reg_name = problem.effect_regressor(step.effect)
        else:
            reg_name = max(result.baseline_char.correlations.items(),
                           key=lambda kv: abs(kv[1][1]))[0]
        axes[0].set_xlabel("validation sample time [s] (evaluated samples)")
        axes[0].set_ylabel(f"residual measured − model [{u}]")
        axes[0].legend()
        reg = problem.regressors(fitted).get(reg_name)
        diag = getattr(problem, "diagnostic_residual", None)
        ylab = f"residual [{u}]"
        if diag is not None:  # regressors live on the diagnostic residual (vehicle: windows)
            y_before = diag(fitted)
            y_after = diag(step.fitted) if step is not None and step.fitted is not None else None
            ylab = f"{getattr(problem, 'diagnostic_quantity', 'residual')} " \
                   f"[{getattr(problem, 'diagnostic_unit', '')}]"
        else:
            y_before = before * k
            y_after = step.residual_after * k if step is not None else None
        if reg is not None and reg.size == y_before.size:
            axes[1].plot(reg, y_before, ".", ms=1, alpha=0.4, label="before")
            if y_after is not None and y_after.size == reg.size:
                axes[1].plot(reg, y_after, ".", ms=1, alpha=0.4, label="after")
            axes[1].set_xlabel(reg_name)
            axes[1].set_ylabel(ylab)
            axes[1].legend(markerscale=8)
        title = f"step {n + 1}: {step.effect}" if step is not None else "baseline (no effect)"
        fig.suptitle(f"{problem.model_name} — {title}")
        fig.tight_layout()
        name = folder / (f"step{n + 1}_{step.effect}.png" if step is not None
                         else "baseline_residual.png")
        with atomic_path(name) as tmp:
            fig.savefig(tmp, dpi=90)
        plt.close(fig)
        written.append(str(name))
        if step is not None:
            before = step.residual_after
            fitted = step.fitted if step.fitted is not None else result.final
    return written
