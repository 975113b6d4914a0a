"""A richer reference motor, used to test calibration because no measured EMRAX log is public.

It differs from the controller's a priori model in ways a real motor would: a finer mesh (three
radial sections), iron loss in the tooth (hysteresis + eddy, rising with electrical frequency,
absent from the controller's copper-only model), a different coolant coupling (other convection and
contact values, and the coolant warming through the motor so the hub sees more than the logged
inlet temperature), and other heat capacities. Its sensor reading is its own sensor node plus noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from controller.cli_contract import atomic_output
from controller.thermal.lptn import FloatArray, discretise
from controller.thermal.params import Calibration, MotorThermalParameters
from controller.thermal.tooth import build_tooth_network, tooth_copies


@dataclass(frozen=True)
class ReferenceMotor:
    """Knobs of the reference motor (the 'truth' the fit never sees)."""

    convection_scale: float = 1.6
    contact_scale: float = 0.6
    capacitance_scale: float = 1.25
    winding_sections: int = 3
    hysteresis_w_per_hz: float = 0.08  # whole-motor iron loss P = k_h f + k_e f^2, f electrical
    eddy_w_per_hz2: float = 1.0e-4
    pole_pairs: int = 10
    coolant_flow_w_k: float = 6.0 / 60.0 * 4186.0  # 6 l/min of water: m_dot cp [W/K]
    noise_c: float = 0.1


def endurance_profile(
    duration_s: float = 2000.0,
    dt_s: float = 0.5,
    seed: int = 7,
    current_scale: float = 1.0,
    coolant_start_c: float = 25.0,
) -> dict[str, FloatArray]:
    """Endurance-like inputs: ~75 s laps of current/speed pulses, driver change, warming coolant.

    ``current_scale`` multiplies the current only (speeds, hence iron loss, stay): a different
    copper/iron loss mix than the default profile, for validation.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, dt_s)
    lap = 75.0
    phase = (t % lap) / lap
    # straights (high current, high speed) and corners (low current) within each lap
    pattern = 0.5 + 0.5 * np.sin(2 * math.pi * 3 * phase) * np.sin(2 * math.pi * phase + 0.4)
    i_rms = 25.0 + 150.0 * np.clip(pattern, 0.0, 1.0) ** 1.5
    speed = 1500.0 + 4500.0 * np.clip(pattern, 0.0, 1.0) ** 0.7
    i_rms = current_scale * i_rms * (1.0 + 0.05 * rng.standard_normal(t.size))
    stop = (t > 0.45 * duration_s) & (t < 0.45 * duration_s + 180.0)  # driver change
    i_rms[stop] = 0.0
    speed[stop] = 0.0
    coolant = coolant_start_c + 15.0 * (1.0 - np.exp(-t / 600.0))
    return {"time_s": t, "i_rms_a": np.abs(i_rms), "speed_rpm": speed, "coolant_c": coolant}


def simulate_reference(
    params: MotorThermalParameters,
    profile: dict[str, FloatArray],
    ref: ReferenceMotor,
    initial_c: float | None = None,
    seed: int = 11,
) -> FloatArray:
    """Sensor-node temperature [°C] of the reference motor for the profile (plus noise)."""
    rich = replace(
        params,
        winding_sections=ref.winding_sections,
        calibration=Calibration(ref.convection_scale, ref.contact_scale, ref.capacitance_scale),
    )
    net = build_tooth_network(rich)
    copies = tooth_copies(rich)
    t = profile["time_s"]
    dt = float(t[1] - t[0])
    d = discretise(net, dt)
    a, b = net.copper_coefficients()
    iron = np.array([name.startswith("iron_") for name in net.node_names], dtype=float)
    cap = np.asarray(net.capacitance_j_k)
    iron_share = iron * cap / float(np.sum(iron * cap))
    g_cool = net.boundary_matrix_w_k()[:, 0]
    sensor = net.index(net.sensor_node)
    x = np.full(net.n_nodes, profile["coolant_c"][0] if initial_c is None else initial_c)
    out = np.empty(t.size)
    for k in range(t.size):
        out[k] = x[sensor]
        i2 = profile["i_rms_a"][k] ** 2
        f_el = ref.pole_pairs * profile["speed_rpm"][k] / 60.0
        p_fe = ref.hysteresis_w_per_hz * f_el + ref.eddy_w_per_hz2 * f_el * f_el
        q = i2 * (a + b * x) + iron_share * p_fe / copies
        # coolant warms through the motor: the hub sees inlet + half the rise
        heat_to_coolant_w = copies * float(g_cool @ (x - profile["coolant_c"][k]))
        t_local = profile["coolant_c"][k] + 0.5 * max(heat_to_coolant_w, 0.0) / ref.coolant_flow_w_k
        x = d.ad @ x + d.bq @ q + d.bb[:, 0] * t_local
    rng = np.random.default_rng(seed)
    return np.asarray(out + ref.noise_c * rng.standard_normal(t.size), dtype=float)


def write_reference_csv(
    path: str,
    params: MotorThermalParameters,
    duration_s: float = 2000.0,
    dt_s: float = 0.5,
    ref: ReferenceMotor | None = None,
    seed: int = 7,
    current_scale: float = 1.0,
    coolant_start_c: float = 25.0,
) -> None:
    """Write a reference log with columns time_s, i_rms_a, speed_rpm, coolant_c, winding_c."""
    ref = ref or ReferenceMotor()
    prof = endurance_profile(duration_s, dt_s, seed, current_scale, coolant_start_c)
    winding = simulate_reference(params, prof, ref, seed=seed + 4)
    cols = [prof["time_s"], prof["i_rms_a"], prof["speed_rpm"], prof["coolant_c"], winding]
    with atomic_output(path) as fh:
        fh.write("time_s,i_rms_a,speed_rpm,coolant_c,winding_c\n")
        for row in zip(*cols, strict=True):
            fh.write(",".join(f"{v:.4f}" for v in row) + "\n")


def main(argv: list[str] | None = None) -> int:
    """``python -m sim_harness.thermal.reference OUT.csv [options]``: write a reference log."""
    import argparse

    from controller.thermal.params import load_motor_thermal_parameters

    parser = argparse.ArgumentParser(
        prog="python -m sim_harness.thermal.reference",
        description="Write a log of the richer reference motor (synthetic, not a measurement).",
    )
    parser.add_argument("out")
    parser.add_argument("--config", default="config/motors/emrax188hv.toml")
    parser.add_argument("--duration", type=float, default=2000.0)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--current-scale", type=float, default=1.0)
    parser.add_argument("--coolant-start", type=float, default=25.0)
    args = parser.parse_args(argv)
    write_reference_csv(
        args.out,
        load_motor_thermal_parameters(args.config),
        duration_s=args.duration,
        seed=args.seed,
        current_scale=args.current_scale,
        coolant_start_c=args.coolant_start,
    )
    print(f"reference log (richer reference motor, not a measurement): {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
