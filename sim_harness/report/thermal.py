"""Report ``thermal``: the EMRAX 188 stator-tooth network — ``powerctl thermal check`` at the
peak and the nominal current (Quilici et al. 2026, Fig. 6b), and ``powerctl fit thermal`` on
logs of the richer reference motor (no measured EMRAX log is public)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sim_harness.report.context import FIGURE_DPI, ReportContext

REPO = Path(__file__).resolve().parents[2]
MOTOR = REPO / "config" / "motors" / "emrax188hv.toml"
#: (current A RMS, what it is) of the consistency checks; coolant 25 °C
CHECKS = ((200.0, "peak"), (100.0, "nominal"))
COOLANT_C = 25.0
#: full: 1800 s at the controller's 0.1 s step; --quick: 300 s at 0.5 s
CHECK = {False: (1800.0, 0.1), True: (300.0, 0.5)}
#: reference logs (fit, validation): duration s, seed, current scale, coolant start °C
LOGS = {"fit": (2000.0, 7, 1.0, 25.0), "validation": (1500.0, 99, 0.85, 35.0)}
QUICK_LOG_S = 400.0


def thermal_section(ctx: ReportContext) -> None:
    """The checks (text tables and node plots) and the calibration table and plot."""
    from controller.thermal.model import MotorThermalModel
    from controller.thermal.params import load_motor_thermal_parameters
    from sim_harness.thermal.check import format_check, plot_check, run_check

    params = load_motor_thermal_parameters(MOTOR)
    duration, dt = CHECK[ctx.quick]
    ctx.heading("Consistency check: constant current, fixed coolant")
    ctx.text(
        "The runtime model (the car's `MotorThermalModel`) held at a constant RMS current with the"
        f" coolant at {COOLANT_C:g} °C from a soak, checked against the exact steady state of the"
        " conductance network and an independent energy balance (heat in = heat to the coolant,"
        " integrated by the trapezoidal rule, + heat stored). Command: `powerctl thermal check"
        f" --config config/motors/{MOTOR.name} --current I --coolant {COOLANT_C:g} --duration"
        f" {duration:g} --dt {dt:g} --plot OUT.png`.")
    for current, what in CHECKS:
        model = MotorThermalModel(params, dt, COOLANT_C)
        result = run_check(model, current, COOLANT_C, duration, params.t_max_c)
        ctx.text(f"**{current:g} A RMS ({what} current)**, {duration:g} s, step {dt:g} s:")
        ctx.code(format_check(result))
        filename = f"check_{current:g}A.png"
        ctx.figures.mkdir(parents=True, exist_ok=True)
        plot_check(result, str(ctx.figures / filename), dpi=FIGURE_DPI)
        ctx.add_figure(filename, f"node temperatures at {current:g} A RMS, coolant"
                                 f" {COOLANT_C:g} °C")
    _calibration(ctx, params)


def _calibration(ctx: ReportContext, params: Any) -> None:
    from sim_harness.thermal.fit import error_stats, fit_thermal, read_thermal_csv, simulate_log
    from sim_harness.thermal.reference import ReferenceMotor, write_reference_csv

    ctx.heading("Calibration on the reference motor")
    logs = {}
    for name, (duration, seed, scale, coolant) in LOGS.items():
        path = ctx.scratch / f"{name}.csv"
        write_reference_csv(str(path), params, duration_s=QUICK_LOG_S if ctx.quick else duration,
                            seed=seed, current_scale=scale, coolant_start_c=coolant)
        logs[name] = read_thermal_csv(path)
    fit = fit_thermal(params, logs["fit"])
    calibrated = params.with_calibration(fit.calibration)
    ctx.text(
        "No measured EMRAX 188 log is public, so the fit is shown on logs of a richer reference"
        " motor (`sim_harness/thermal/reference.py`: three radial sections, iron loss, other"
        " convection, contact and capacities, the coolant warming through the motor, 0.1 K sensor"
        " noise) that the model does not contain: an endurance-like fit log (seed 7) and a"
        " validation log with another current/speed mix (seed 99, current ×0.85, coolant from"
        " 35 °C). Command: `python -m sim_harness.thermal.reference OUT.csv [--seed S --duration D"
        " --current-scale K --coolant-start T]`, then `powerctl fit thermal --data fit.csv"
        " --validate val.csv`.")
    rows: list[list[Any]] = []
    traces: dict[str, Any] = {}
    for name, log in logs.items():
        measured = log.columns["winding_c"]
        for label, p in (("a priori", params), ("calibrated", calibrated)):
            model = simulate_log(p, log, fit.target_node)
            st = error_stats(model, measured)
            rows.append([f"{name}, {label}", st["max_abs_error_c"], st["mean_abs_error_c"],
                         st["rmse_c"], st["mean_error_c"]])
            if name == "validation":
                traces[label] = model
        if name == "validation":
            traces["measured"] = measured
            traces["time_s"] = log.columns["time_s"]
    ctx.table(["log", "max abs error K", "mean abs error K", "RMSE K", "bias K"],
              [[r[0], *(round(x, 2) for x in r[1:])] for r in rows])
    c, ref = fit.calibration, ReferenceMotor()
    ctx.text(f"Fitted: convection ×{c.convection_scale:.4g}, extra contact"
             f" +{c.contact_scale:.4g} × the typical contact resistance, capacitance"
             f" ×{c.capacitance_scale:.4g} (the reference motor: ×{ref.convection_scale:g},"
             f" +{ref.contact_scale:g}, ×{ref.capacitance_scale:g}; the unmodelled iron loss and"
             " coolant warming are absorbed into the factors).")
    _trace_plot(ctx, traces)


def _trace_plot(ctx: ReportContext, traces: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.4))
    t = traces["time_s"]
    ax.plot(t, traces["measured"], lw=0.8, color="k", label="reference motor (sensor + noise)")
    ax.plot(t, traces["a priori"], lw=0.8, label="model, a priori")
    ax.plot(t, traces["calibrated"], lw=0.8, label="model, calibrated on the fit log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("winding sensor [°C]")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    ctx.figure(fig, "calibration_validation.png",
               "validation log: reference motor and the model before and after calibration")
