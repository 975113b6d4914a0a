"""PNG plots of the residual before and after each step: against time (validation records one
after another, their boundaries drawn) and against the regressor the step's evidence names. Every
axis carries its unit (:data:`REGRESSOR_UNITS`); each title names the model the step starts from
and the effect it adds."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from controller.cli_contract import atomic_path
from controller.errors import InputError
from sim_harness.diagnose.core import LoopResult, Problem, Step

#: Unit of every regressor the diagnose problems offer (battery, vehicle, motor thermal);
#: tests check that none is missing.
REGRESSOR_UNITS: dict[str, str] = {
    # battery
    "current I": "A",
    "charge current min(I, 0)": "A",
    "I·|I|": "A²",
    "sign of recent current (hysteresis state)": "−1…1",
    "current low-pass 10 s": "A",
    "current low-pass 100 s": "A",
    "current low-pass 1000 s": "A",
    "SoC": "fraction",
    "dOCV/dSoC": "V per unit SoC",
    "∫I dt × dOCV/dSoC": "Ah·V",
    "elapsed time × dOCV/dSoC": "s·V",
    "ΔT": "K",
    "ΔT·I": "K·A",
    "current low-pass 30 s × dOCV/dSoC": "A·V",
    "current step ΔI": "A",
    "charge current below SoC 0.2": "A",
    # vehicle (10 s window means)
    "grade power m g sin α · v": "W",
    "auxiliary power P_aux": "W",
    "regeneration power min(P_batt, 0)": "W",
    "v²": "m²/s²",
    "v": "m/s",
    "v³": "m³/s³",
    "battery power P_batt": "W",
    "ambient temperature": "°C",
    # motor thermal (low-passed at 100 s)
    "iron-loss shape p_e f (f electrical)": "Hz",
    "f² (eddy)": "Hz²",
    "I² (copper loss)": "A²",
    "I² f²": "A²·Hz²",
    "winding − coolant temperature (model)": "K",
    "winding temperature (model)": "°C",
    "coolant temperature": "°C",
}


def with_unit(name: str) -> str:
    """``name [unit]`` (the name alone when its unit is not known)."""
    unit = REGRESSOR_UNITS.get(name)
    return f"{name} [{unit}]" if unit else name


def model_kind(problem: Problem) -> str:
    """Short name of the model (the part of ``model_name`` before its details)."""
    return problem.model_name.split(":")[0].split("(")[0].strip()


def start_model(added: list[str]) -> str:
    """The model a step starts from: ``baseline + effect + …``."""
    return "baseline" + "".join(f" + {e}" for e in added)


def step_title(kind: str, number: int, added: list[str], effect: str | None,
               regressor: str) -> str:
    """Title of step ``number`` (``effect`` None: the baseline plot of a run with no step)."""
    if effect is None:
        return f"{kind}: baseline, no effect added (largest correlation: {regressor})"
    return f"{kind}, step {number}: {start_model(added)}, adding {effect}"


def validation_segments(problem: Problem) -> list[tuple[str, int]]:
    """(name, evaluated samples) of each validation record, in the residual's order."""
    vals = getattr(problem, "vals", None)
    if vals is not None:  # battery: CellData with evaluation masks
        return [(Path(v.name).stem, int(np.count_nonzero(v.mask))) for v in vals]
    val = getattr(problem, "val", None)
    if isinstance(val, list):  # vehicle: trips, valid samples
        return [(r.trip.name, int(np.count_nonzero(r.sig.valid > 0.5))) for r in val]
    return []


def _boundaries(ax: Any, segments: list[tuple[str, int]], n: int, dt: float) -> None:
    if len(segments) < 2 or sum(k for _, k in segments) != n:
        return
    start = 0
    for name, k in segments:
        if start:
            ax.axvline(start * dt, color="0.3", lw=0.6, ls="--")
        ax.annotate(name, ((start + 0.5 * k) * dt, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(0, 2), textcoords="offset points", ha="center", va="bottom",
                    fontsize=6, color="0.3", rotation=0 if len(segments) < 6 else 30)
        start += k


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
    kind = model_kind(problem)
    segments = validation_segments(problem)
    written: list[str] = []
    before = result.baseline_residual
    fitted: Any = result.baseline
    items: list[Step | None] = list(result.steps) if result.steps else [None]
    added: list[str] = []
    for n, step in enumerate(items):
        fig, axes = plt.subplots(1, 2, figsize=(13, 4.5), layout="constrained")
        t = np.arange(before.size) * dt
        axes[0].plot(t, before * k, lw=0.6, label=f"before: {start_model(added)}")
        if step is not None:
            axes[0].plot(t, step.residual_after * k, lw=0.6, label=f"after: + {step.effect}")
            reg_name = problem.effect_regressor(step.effect)
        else:
            reg_name = max(result.baseline_char.correlations.items(),
                           key=lambda kv: abs(kv[1][1]))[0]
        _boundaries(axes[0], segments, before.size, dt)
        axes[0].set_xlabel("validation time [s] (evaluated samples; records one after another)")
        axes[0].set_ylabel(f"residual measured − model [{u}]")
        axes[0].legend(fontsize=7)
        reg = problem.regressors(fitted).get(reg_name)
        diag = getattr(problem, "diagnostic_residual", None)
        ylab = f"residual measured − model [{u}]"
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
            axes[1].set_xlabel(with_unit(reg_name))
            axes[1].set_ylabel(ylab)
            axes[1].legend(markerscale=8, fontsize=7)
        fig.suptitle(step_title(kind, n + 1, added, step.effect if step else None, reg_name),
                     fontsize=10)
        name = folder / (f"step{n + 1}_{step.effect}.png" if step is not None
                         else "baseline_residual.png")
        with atomic_path(name) as tmp:
            fig.savefig(tmp, dpi=90, bbox_inches="tight")
        plt.close(fig)
        written.append(str(name))
        if step is not None:
            added.append(step.effect)
            before = step.residual_after
            fitted = step.fitted if step.fitted is not None else result.final
    return written
