"""Consistency check as Quilici et al. 2026, Fig. 6b: constant current, fixed coolant temperature.

Runs the runtime model (the same ``MotorThermalModel`` the car uses) and checks it against the exact
steady state of the conductance network and an independent energy balance:
heat in (copper loss injected per step) = heat to coolant (trapezoidal integral of
G_b (T_hub - T_c)) + heat stored (Σ C_i ΔT_i).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.errors import ConfigError, InputError
from controller.thermal.lptn import FloatArray, ThermalNetwork
from controller.thermal.model import MotorThermalModel
from controller.thermal.predictor import predictor_for


@dataclass(frozen=True)
class CheckResult:
    """Outcome of :func:`run_check` (temperatures in °C, times in s, energies in J)."""

    nodes: tuple[str, ...]
    times_s: FloatArray
    temps_c: FloatArray  # (len(times_s), n_nodes)
    steady_state_c: dict[str, float] | None
    runaway_current_a: float
    hottest: str
    farthest_winding_node: str
    energy_in_j: float
    energy_to_coolant_j: float
    energy_stored_j: float
    time_to_95pct_s: float | None
    time_to_t_max_s: float | None
    t_max_c: float

    @property
    def energy_balance_error(self) -> float:
        """|in - to coolant - stored| / in."""
        gap = self.energy_in_j - self.energy_to_coolant_j - self.energy_stored_j
        return abs(gap) / self.energy_in_j if self.energy_in_j > 0.0 else 0.0

    def to_json(self) -> dict[str, object]:
        """The JSON document of ``powerctl thermal check --json``."""
        return {
            "nodes": list(self.nodes),
            "steady_state_c": self.steady_state_c,
            "hottest": self.hottest,
            "farthest_winding_node": self.farthest_winding_node,
            "energy_balance_error": self.energy_balance_error,
            "time_to_95pct_s": self.time_to_95pct_s,
            "thermal_runaway": self.steady_state_c is None,
            "runaway_current_a": self.runaway_current_a,
            "time_to_t_max_s": self.time_to_t_max_s,
            "t_max_c": self.t_max_c,
            "final_c": dict(zip(self.nodes, (float(t) for t in self.temps_c[-1]), strict=True)),
            "duration_s": float(self.times_s[-1]),
        }


def farthest_winding_node(network: ThermalNetwork) -> str:
    """The heated node that comes first on the heat path (farthest from the coolant)."""
    order = network.heat_path or network.node_names
    for name in order:
        if network.loss_share[network.index(name)] > 0.0:
            return name
    raise ConfigError("thermal network: no heated (winding) node")


def _time_to_95pct(
    network: ThermalNetwork, t0_c: float, i_rms_a: float, coolant_c: float, steady: FloatArray
) -> float:
    """First time the hottest steady-state node covers 95 % of its rise (exact trajectory)."""
    pred = predictor_for(network)
    k = int(np.argmax(steady))
    target = t0_c + 0.95 * (steady[k] - t0_c)
    x0 = np.full(network.n_nodes, t0_c)

    def value(t: float) -> float:
        return float(pred.trajectory_c(x0, i_rms_a, coolant_c, (t,))[0, k])

    hi = 1.0
    while value(hi) < target:
        hi *= 2.0
        if hi > 1e9:
            raise ConfigError("thermal check: 95 % of the steady state is not reached")
    lo = 0.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if value(mid) < target:
            lo = mid
        else:
            hi = mid
    return hi


def run_check(
    model: MotorThermalModel, current_a: float, coolant_c: float, duration_s: float, t_max_c: float
) -> CheckResult:
    """Hold ``current_a`` [A RMS], coolant at ``coolant_c`` [°C], ``duration_s`` from a soak."""
    if not (current_a >= 0.0 and math.isfinite(current_a)):
        raise InputError(f"--current {current_a}: expected a finite RMS current >= 0 A")
    if not duration_s > 0.0:
        raise InputError(f"--duration {duration_s}: expected a positive number of seconds")
    net = model.network
    dt = model.dt_s
    n_steps = max(1, round(duration_s / dt))
    model.reset(coolant_c)
    a, b = net.copper_coefficients()
    gb = net.boundary_matrix_w_k()[:, 0]
    cap = np.asarray(net.capacitance_j_k)
    i2 = current_a * current_a
    temps = np.empty((n_steps + 1, net.n_nodes))
    temps[0] = model.temps_c
    e_in = 0.0
    runaway = predictor_for(net).runaway_current_a()
    with np.errstate(over="ignore", invalid="ignore"):  # a runaway is reported, not warned
        for k in range(n_steps):
            x = temps[k]
            e_in += float(np.sum(i2 * (a + b * x))) * dt
            model.step(current_a, coolant_c)
            temps[k + 1] = model.temps_c
            if not np.isfinite(temps[k + 1]).all():
                raise InputError(
                    f"--current {current_a:g} A: the temperatures diverge after {k * dt:.1f} s"
                    f" (thermal runaway above {runaway:.1f} A RMS: copper-loss feedback exceeds"
                    " the cooling), so the check has no answer; expected a current below"
                    f" {runaway:.1f} A or a shorter --duration")
    flux = (temps - coolant_c) @ gb  # W to the coolant at every sample
    e_cool = float(np.sum(0.5 * (flux[1:] + flux[:-1])) * dt)
    e_stored = float(cap @ (temps[-1] - temps[0]))
    times = np.arange(n_steps + 1, dtype=np.float64) * dt
    steady: dict[str, float] | None = None
    t95: float | None = None
    if current_a < runaway:
        ss = net.steady_state_c(current_a, [coolant_c])
        steady = dict(zip(net.node_names, (float(t) for t in ss), strict=True))
        hottest = net.node_names[int(np.argmax(ss))]
        t95 = _time_to_95pct(net, coolant_c, current_a, coolant_c, ss) if current_a > 0 else 0.0
    else:
        hottest = net.node_names[int(np.argmax(temps[-1]))]
    over = np.nonzero(temps.max(axis=1) > t_max_c)[0]
    t_max_time = float(times[over[0]]) if over.size else None
    return CheckResult(
        nodes=net.node_names,
        times_s=times,
        temps_c=temps,
        steady_state_c=steady,
        runaway_current_a=runaway,
        hottest=hottest,
        farthest_winding_node=farthest_winding_node(net),
        energy_in_j=e_in,
        energy_to_coolant_j=e_cool,
        energy_stored_j=e_stored,
        time_to_95pct_s=t95,
        time_to_t_max_s=t_max_time,
        t_max_c=t_max_c,
    )


def format_check(result: CheckResult, rows: int = 10) -> str:
    """Text table: node temperatures over time, then steady state and the checks."""
    names = result.nodes
    width = max(9, *(len(n) for n in names))
    head = f"{'t [s]':>8} " + " ".join(f"{n:>{width}}" for n in names)
    lines = [head]
    n = len(result.times_s)
    picks = sorted({round(k * (n - 1) / rows) for k in range(rows + 1)})
    for i in picks:
        temps = " ".join(f"{t:>{width}.1f}" for t in result.temps_c[i])
        lines.append(f"{result.times_s[i]:>8.0f} " + temps)
    if result.steady_state_c is not None:
        lines.append(
            f"{'steady':>8} "
            + " ".join(f"{result.steady_state_c[name]:>{width}.1f}" for name in names)
        )
    else:
        lines.append(
            f"steady state: none — thermal runaway above {result.runaway_current_a:.1f} A "
            "(copper-loss feedback exceeds the cooling)"
        )
    lines.append(
        f"hottest node: {result.hottest}; farthest winding section: {result.farthest_winding_node}"
    )
    lines.append(
        f"energy: in {result.energy_in_j:.6g} J, to coolant {result.energy_to_coolant_j:.6g} J,"
        f" stored {result.energy_stored_j:.6g} J, balance error "
        f"{result.energy_balance_error * 100:.4f} %"
    )
    t95 = "n/a" if result.time_to_95pct_s is None else f"{result.time_to_95pct_s:.0f} s"
    ttmax = "not reached" if result.time_to_t_max_s is None else f"{result.time_to_t_max_s:.1f} s"
    lines.append(
        f"time to 95 % of steady state: {t95}; hottest node above "
        f"{result.t_max_c:g} °C after: {ttmax}"
    )
    return "\n".join(lines)


def plot_check(result: CheckResult, path: str, dpi: int = 110) -> None:
    """Node temperatures over time (the style of Quilici et al. 2026, Fig. 6b) to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for k, name in enumerate(result.nodes):
        ax.plot(result.times_s, result.temps_c[:, k], label=name)
    ax.axhline(result.t_max_c, color="k", ls="--", lw=0.8, label=f"T_max {result.t_max_c:g} °C")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("temperature [°C]")
    ax.set_title("Motor tooth network at constant current (consistency check)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
