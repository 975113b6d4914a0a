"""Why the controller's winding estimate differs from the simulated truth, in words and figures.

The plant's truth motor is the controller's thermal network with other calibration multipliers
(``[motor_thermal]`` of the sim config) and an iron loss (``[powertrain] iron_loss_w_per_krpm2``)
that the controller's model lacks: a deliberate model error, so that the closed loop exercises
estimation error. :func:`thermal_offset_note` states it on ``temperatures.png``; running this
module measures how much of the offset each difference explains::

    python -m sim_harness.sim.thermal_offset [--duration 820]

It runs the scenario four times (as configured; without the iron loss; with the multipliers at
1; both, i.e. truth = model) and prints truth − estimate of the RL winding at its hottest point.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from sim_harness.sim.config import SimSettings

#: The accuracy Quilici et al. (2026) state for their motor network (max error) [K].
PAPER_ACCURACY_K = 4.8


def truth_differences(sim: SimSettings) -> list[str]:
    """The truth motor's differences from the controller's model, as short phrases."""
    mt, pt = sim.motor_thermal, sim.powertrain
    out = []
    if pt.iron_loss_w_per_krpm2 > 0.0:
        out.append(f"iron loss {pt.iron_loss_w_per_krpm2:g} W/krpm² (the model has none)")
    for name, value in (("convection", mt.convection_scale), ("contact", mt.contact_scale),
                        ("capacitance", mt.capacitance_scale)):
        if value != 1.0:
            out.append(f"{name} ×{value:g}")
    return out


def thermal_offset_note(sim: SimSettings) -> str:
    """Two lines for temperatures.png: the cause of the estimate–truth offset."""
    diffs = truth_differences(sim)
    if not diffs:
        return "truth motor = the controller's model (sim config): no model error"
    return ("model error, on purpose: the truth motor has " + ", ".join(diffs) + "\n"
            f"(sim config); Quilici et al. (2026) state {PAPER_ACCURACY_K:g} K max — the "
            "estimate runs cold, so the thermal limit acts late")


def _variants(sim: SimSettings) -> list[tuple[str, SimSettings]]:
    no_iron = dataclasses.replace(sim, powertrain=dataclasses.replace(
        sim.powertrain, iron_loss_w_per_krpm2=0.0))
    ones = {"convection_scale": 1.0, "contact_scale": 1.0, "capacitance_scale": 1.0}

    def matched(s: SimSettings) -> SimSettings:
        return dataclasses.replace(s, motor_thermal=dataclasses.replace(s.motor_thermal, **ones))

    return [("as configured", sim), ("no iron loss", no_iron),
            ("multipliers 1", matched(sim)), ("truth = model", matched(no_iron))]


def offset_at_hottest(rows: list[tuple[float, ...]]) -> tuple[float, float, float]:
    """(time [s], truth [°C], truth − estimate [K]) of the RL winding at its hottest sample."""
    from sim_harness.sim.run import COLUMNS

    w, e, t = (COLUMNS.index(c) for c in ("winding_rl_c", "est_winding_rl_c", "t_s"))
    hottest = max(rows, key=lambda r: r[w])
    return hottest[t], hottest[w], hottest[w] - hottest[e]


def main(argv: list[str] | None = None) -> int:
    """Print the offset for the four variants of the module docstring."""
    from controller.config.loader import load_settings
    from sim_harness.sim.command import DEFAULT_CONFIG, DEFAULT_SIM_CONFIG
    from sim_harness.sim.config import load_sim_settings
    from sim_harness.sim.run import RunOptions, run_closed_loop

    p = argparse.ArgumentParser(prog="python -m sim_harness.sim.thermal_offset",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(DEFAULT_CONFIG), help="controller config (TOML)")
    p.add_argument("--sim-config", default=str(DEFAULT_SIM_CONFIG), help="sim config (TOML)")
    p.add_argument("--duration", type=float, default=820.0,
                   help="simulated seconds (default 820: the first stint, to the driver change)")
    args = p.parse_args(argv)
    settings = load_settings(args.config)
    sim = load_sim_settings(args.sim_config)
    print(f"{'truth motor':16s} {'hottest at':>10s} {'truth':>8s} {'truth − estimate':>17s}")
    for label, variant in _variants(sim):
        run = run_closed_loop(settings, variant, None,
                              RunOptions(duration_s=args.duration, progress=False))
        t, truth, diff = offset_at_hottest(run.rows)
        print(f"{label:16s} {t:8.0f} s {truth:6.1f} °C {diff:+14.1f} K", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
