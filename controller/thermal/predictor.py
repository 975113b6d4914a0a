"""Horizon predictor: node temperatures at t + H for a constant I_rms, and the largest constant
I_rms that keeps the hottest node <= T_max over the horizon.

At constant current the copper loss ``Q_i = I^2 (a_i + b_i T_i)`` is affine in T, so the network
is a linear system with the effective matrix ``M(I) = L - I^2 diag(b)``:
``C dT/dt = -M T + I^2 a + G_b T_b``. Its solution is exact through the symmetric eigendecomposition
(see :mod:`controller.thermal.lptn`), including currents above the runaway limit.

Speed (runtime path): ``temps_at_horizon`` is one 7x7 symmetric eigendecomposition plus a few
vector operations (≈ 20 µs). ``max_constant_current_a`` uses a :class:`HorizonTable` built once per
(network, horizon, upper current) — exact coefficient tensors on a grid of I^2, refined until cubic
interpolation is within 0.02 K — so a call is a few small matrix-vector products (≈ 20-30 µs, see
``sim_harness/bench/thermal_models.py``). The first call for a new horizon builds the table (tens of
ms): call :func:`prepare_horizons` at start-up. States outside the table's envelope (-50..400 °C)
fall back to the exact root find (Illinois iterations on I^2, ≈ 0.5 ms).

Losses beyond copper (``ThermalNetwork.losses``): the present speed is held over the horizon (the
limit is on current, not speed), so the iron loss is a constant heat input and the AC copper factor
a constant multiplier of I^2; the network stays linear and the prediction is the superposition
described in :mod:`controller.thermal.horizon`. An ambient boundary is held at the present ambient
temperature. ``speed_rpm=None`` / ``ambient_temp_c=None`` take the model's last valid values
(``last_speed_rpm``, ``last_ambient_temp_c``) when it has them, else 0 rpm and the file's ambient.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache
from typing import Protocol

import numpy as np

from controller.errors import ConfigError
from controller.thermal.horizon import HorizonTable, instants_s
from controller.thermal.lptn import FloatArray, ThermalNetwork, modal_decomposition
from controller.thermal.roots import largest_below

#: Horizon tables kept per network (one per (horizon, upper current) pair).
MAX_TABLES = 8


class ModelState(Protocol):
    """Anything with a network and node temperatures (e.g. a MotorThermalModel)."""

    @property
    def network(self) -> ThermalNetwork: ...

    @property
    def temps_c(self) -> tuple[float, ...]: ...


@dataclass(frozen=True)
class ThermalState:
    """A network and its node temperatures [°C] (for predictions without a runtime model)."""

    network: ThermalNetwork
    temps_c: tuple[float, ...]


class ThermalPredictor:
    """Closed-form predictions for one network (matrices precomputed)."""

    def __init__(self, network: ThermalNetwork) -> None:
        self.network = network
        self._lap = network.laplacian_w_k()
        self._a, self._b = network.copper_coefficients()
        self._gb = network.boundary_matrix_w_k()[:, 0]
        self._losses = network.losses
        self._amb = (
            network.boundary_matrix_w_k()[:, 1] if len(network.boundary_names) > 1 else None
        )
        self._iron = (
            np.asarray(network.losses.iron_share, dtype=float)
            if network.losses.iron_share
            else None
        )
        self._c_inv = 1.0 / np.asarray(network.capacitance_j_k)
        # symmetric form for the fast exact path: A = -C^-1 M ~ S (-S M S) S^-1, S = C^-1/2
        self._s = np.sqrt(self._c_inv)
        self._sym_lap = -(self._s[:, None] * self._lap * self._s[None, :])
        self._sym_lap = 0.5 * (self._sym_lap + self._sym_lap.T)
        self._sym_b_mat = np.diag(self._c_inv * self._b)  # S diag(b) S
        self._tables: OrderedDict[tuple[float, float], HorizonTable] = OrderedDict()

    def _sources(
        self, i_rms_a: float, coolant_temp_c: float, speed_rpm: float, ambient_temp_c: float | None
    ) -> tuple[float, FloatArray]:
        """(copper-heating s = I^2 (1 + k_ac f^2) [A^2], constant heat input [W] per node)."""
        lo = self._losses
        i2 = i_rms_a * i_rms_a * lo.ac_factor(speed_rpm)
        q = i2 * self._a + self._gb * coolant_temp_c
        if self._amb is not None:
            t_amb = lo.ambient_temp_c if ambient_temp_c is None else ambient_temp_c
            q = q + self._amb * t_amb
        if self._iron is not None:
            q = q + self._iron * lo.iron_loss_w(speed_rpm)
        return i2, q

    def trajectory_c(
        self,
        temps_c: tuple[float, ...] | FloatArray,
        i_rms_a: float,
        coolant_temp_c: float,
        times_s: tuple[float, ...] | FloatArray,
        speed_rpm: float = 0.0,
        ambient_temp_c: float | None = None,
    ) -> FloatArray:
        """Node temperatures [°C] at each of ``times_s`` (shape (len(times), n_nodes)) with
        ``i_rms_a`` [A], ``speed_rpm`` and the boundary temperatures [°C] held."""
        i2, q = self._sources(i_rms_a, coolant_temp_c, speed_rpm, ambient_temp_c)
        modal = modal_decomposition(self.network.capacitance_j_k, self._lap - i2 * np.diag(self._b))
        z0 = modal.w @ np.asarray(temps_c, dtype=float)
        u = modal.w @ (self._c_inv * q)
        times = np.asarray(times_s, dtype=float)
        x = np.multiply.outer(times, modal.lam_1_s)  # (n_times, n_nodes)
        small = np.abs(x) < 1e-8
        safe = np.where(small, 1.0, modal.lam_1_s[None, :])
        f1 = np.where(small, times[:, None] * (1.0 + 0.5 * x), np.expm1(x) / safe)
        return np.asarray((np.exp(x) * z0 + f1 * u) @ modal.v.T, dtype=float)

    def temps_at_horizon_c(
        self,
        temps_c: tuple[float, ...] | FloatArray,
        i_rms_a: float,
        coolant_temp_c: float,
        horizon_s: float,
        speed_rpm: float = 0.0,
        ambient_temp_c: float | None = None,
    ) -> FloatArray:
        """Node temperatures [°C] after holding ``i_rms_a`` (and ``speed_rpm``) for ``horizon_s``
        (exact, ≈ 20 µs)."""
        i2, heat = self._sources(i_rms_a, coolant_temp_c, speed_rpm, ambient_temp_c)
        lam, q = np.linalg.eigh(self._sym_lap + i2 * self._sym_b_mat)
        s = self._s
        z0 = (np.asarray(temps_c, dtype=float) / s) @ q
        src = (s * heat) @ q
        x = lam * horizon_s
        if float(np.abs(x).min()) > 1e-8 and float(x.max()) < 700.0:
            out = s * (q @ (np.exp(x) * z0 + np.expm1(x) / lam * src))
        else:  # a mode at (or beyond) the runaway limit: guarded form
            with np.errstate(over="ignore", invalid="ignore"):
                small = np.abs(x) < 1e-8
                f1 = np.where(
                    small, horizon_s * (1.0 + 0.5 * x), np.expm1(x) / np.where(small, 1.0, lam)
                )
                out = s * (q @ (np.exp(x) * z0 + f1 * src))
        return np.asarray(out, dtype=float)

    def peak_over_horizon_c(
        self,
        temps_c: tuple[float, ...] | FloatArray,
        i_rms_a: float,
        coolant_temp_c: float,
        horizon_s: float,
        speed_rpm: float = 0.0,
        ambient_temp_c: float | None = None,
    ) -> float:
        """Hottest node temperature [°C] over the horizon (checked at the table's instants)."""
        times = instants_s(horizon_s)
        return float(
            self.trajectory_c(
                temps_c, i_rms_a, coolant_temp_c, times, speed_rpm, ambient_temp_c
            ).max()
        )

    def table(self, horizon_s: float, i_upper_a: float = 2000.0) -> HorizonTable:
        """The horizon table for (H, upper current), built on first use and cached."""
        key = (float(horizon_s), float(i_upper_a))
        table = self._tables.get(key)
        if table is None:
            table = HorizonTable(self.network, horizon_s, i_upper_a)
            self._tables[key] = table
            while len(self._tables) > MAX_TABLES:
                self._tables.popitem(last=False)
        return table

    def max_constant_current_a(
        self,
        temps_c: tuple[float, ...] | FloatArray,
        coolant_temp_c: float,
        horizon_s: float,
        t_max_c: float,
        i_upper_a: float = 2000.0,
        tol_k: float = 1e-3,
        i_guess_a: float | None = None,
        speed_rpm: float = 0.0,
        ambient_temp_c: float | None = None,
    ) -> float:
        """Largest constant I_rms [A] (<= ``i_upper_a``) keeping the hottest node <= t_max_c over H
        with ``speed_rpm`` [rpm] and the ambient [°C] (None: the file's) held.

        Fast path through the cached :class:`HorizonTable`; the exact root find
        (:meth:`max_constant_current_exact_a`) when the inputs lie outside the table's envelope.
        Returns 0.0 when even zero current exceeds ``t_max_c`` within the horizon, and when a
        temperature, the coolant temperature, the speed or ``t_max_c`` is not finite (NaN, ±inf).
        """
        if not horizon_s > 0.0:
            raise ConfigError(f"thermal predictor: horizon must be > 0 s, got {horizon_s}")
        table = self.table(horizon_s, i_upper_a)
        t_amb = self._losses.ambient_temp_c if ambient_temp_c is None else ambient_temp_c
        if table.covers(temps_c, coolant_temp_c, t_max_c, speed_rpm, t_amb):
            result = table.max_constant_current_a(
                temps_c, coolant_temp_c, t_max_c, speed_rpm, t_amb
            )
            if result is not None:
                return result
        return self.max_constant_current_exact_a(
            temps_c, coolant_temp_c, horizon_s, t_max_c, i_upper_a, tol_k, i_guess_a,
            speed_rpm, t_amb,
        )

    def max_constant_current_exact_a(
        self,
        temps_c: tuple[float, ...] | FloatArray,
        coolant_temp_c: float,
        horizon_s: float,
        t_max_c: float,
        i_upper_a: float = 2000.0,
        tol_k: float = 1e-3,
        i_guess_a: float | None = None,
        speed_rpm: float = 0.0,
        ambient_temp_c: float | None = None,
    ) -> float:
        """As :meth:`max_constant_current_a`, by Illinois iterations on I^2 with an exact
        eigendecomposition per evaluation (≈ 0.5 ms; the reference for the fast path).

        ``i_guess_a`` (e.g. the previous call's answer) narrows the first bracket to ±2 % around it.
        """
        if not horizon_s > 0.0:
            raise ConfigError(f"thermal predictor: horizon must be > 0 s, got {horizon_s}")
        t_amb = self._losses.ambient_temp_c if ambient_temp_c is None else ambient_temp_c
        if not all(
            math.isfinite(t) for t in (*temps_c, coolant_temp_c, t_max_c, speed_rpm, t_amb)
        ):
            return 0.0  # no trustworthy prediction: the safe answer (never raise in the loop)

        def excess(i2: float) -> float:
            return (
                self.peak_over_horizon_c(
                    temps_c, math.sqrt(i2), coolant_temp_c, horizon_s, speed_rpm, t_amb
                )
                - t_max_c
            )

        lo, f_lo = 0.0, excess(0.0)
        if f_lo >= 0.0:
            return 0.0
        # bracket by doubling from a modest current (keeps regula falsi away from runaway values)
        i_hi = min(25.0, i_upper_a)
        if i_guess_a is not None and i_guess_a > 0.0:
            i_hi = min(1.02 * i_guess_a, i_upper_a)
        f_hi = excess(i_hi * i_hi)
        if f_hi > 0.0 and i_guess_a is not None and i_guess_a > 0.0:
            i_lo = 0.98 * i_guess_a
            f_try = excess(i_lo * i_lo)
            if f_try <= 0.0:
                lo, f_lo = i_lo * i_lo, f_try
        while f_hi <= 0.0:
            if i_hi >= i_upper_a:
                return i_upper_a
            lo, f_lo = i_hi * i_hi, f_hi
            i_hi = min(2.0 * i_hi, i_upper_a)
            f_hi = excess(i_hi * i_hi)
        hi = i_hi * i_hi
        lo = largest_below(excess, lo, hi, f_lo, f_hi, tol=tol_k, rel_width=1e-12, max_iter=80)
        return math.sqrt(lo)

    def runaway_current_a(self, speed_rpm: float = 0.0) -> float:
        """I_rms [A] above which no finite steady state exists (copper-loss feedback; the AC
        copper factor at ``speed_rpm`` lowers it by sqrt(1 + k_ac f^2))."""
        heated = self._b > 0.0
        if not heated.any():
            return math.inf
        # smallest λ with det(L - λ diag(b)) = 0, λ = I^2, via the symmetric pencil on all nodes
        b = np.where(heated, self._b, 0.0)
        lap_inv = np.linalg.inv(self._lap)
        s = np.sqrt(b)
        k = s[:, None] * lap_inv * s[None, :]
        mu = float(np.linalg.eigvalsh(0.5 * (k + k.T)).max())
        ac = self._losses.ac_factor(speed_rpm)
        return math.sqrt(1.0 / (mu * ac)) if mu > 0.0 else math.inf


@lru_cache(maxsize=16)
def predictor_for(network: ThermalNetwork) -> ThermalPredictor:
    """A cached predictor per network (networks are immutable and hashable)."""
    return ThermalPredictor(network)


#: Identity cache in front of :func:`predictor_for` (hashing a network costs ≈ 2 µs per call).
_BY_ID: dict[int, tuple[ThermalNetwork, ThermalPredictor]] = {}


def _predictor(network: ThermalNetwork) -> ThermalPredictor:
    entry = _BY_ID.get(id(network))
    if entry is not None and entry[0] is network:
        return entry[1]
    pred = predictor_for(network)
    if len(_BY_ID) >= 64:
        _BY_ID.clear()
    _BY_ID[id(network)] = (network, pred)  # holds the network, so its id stays unique
    return pred


def _held_inputs(
    model_state: ModelState, speed_rpm: float | None, ambient_temp_c: float | None
) -> tuple[float, float | None]:
    """(speed [rpm], ambient [°C] or None) held over the horizon: None or a non-finite value
    takes the model's last valid one (``last_speed_rpm``/``last_ambient_temp_c``) if it has one;
    a non-finite value without one stays NaN (the predictor then answers 0 A)."""
    if speed_rpm is None or not -1e6 < speed_rpm < 1e6:
        held = getattr(model_state, "last_speed_rpm", None)
        speed_rpm = (0.0 if speed_rpm is None else math.nan) if held is None else float(held)
    if ambient_temp_c is None or not -1e4 < ambient_temp_c < 1e4:
        held = getattr(model_state, "last_ambient_temp_c", None)
        ambient_temp_c = (
            (None if ambient_temp_c is None else math.nan) if held is None else float(held)
        )
    return speed_rpm, ambient_temp_c


def temps_at_horizon(
    model_state: ModelState,
    i_rms_a: float,
    coolant_temp_c: float,
    horizon_s: float,
    speed_rpm: float | None = None,
    ambient_temp_c: float | None = None,
) -> dict[str, float]:
    """Node temperatures [°C] by name after holding ``i_rms_a`` [A] (and the speed [rpm]) for
    ``horizon_s`` [s]; speed/ambient None: the model's last valid values (see module docstring)."""
    network = model_state.network
    if network.losses.speed_dependent or len(network.boundary_names) > 1:
        speed, amb = _held_inputs(model_state, speed_rpm, ambient_temp_c)
    else:
        speed, amb = 0.0, None
    temps = _predictor(network).temps_at_horizon_c(
        model_state.temps_c, i_rms_a, coolant_temp_c, horizon_s, speed, amb
    )
    return dict(zip(network.node_names, temps.tolist(), strict=True))


def max_constant_current_a(
    model_state: ModelState,
    coolant_temp_c: float,
    horizon_s: float,
    t_max_c: float,
    i_upper_a: float = 2000.0,
    i_guess_a: float | None = None,
    speed_rpm: float | None = None,
    ambient_temp_c: float | None = None,
) -> float:
    """Largest constant I_rms [A] keeping the hottest node <= ``t_max_c`` [°C] over H [s], with
    the present ``speed_rpm`` (mechanical) [rpm] and ambient [°C] held over the horizon (None: the
    model's last valid values, see module docstring; ignored by a copper-only network).

    Cost: ≈ 20-30 µs through the cached horizon table (``bench_predictor``); the first call for a
    new (horizon, i_upper_a) builds that table (see :func:`prepare_horizons`). ``i_guess_a`` is only
    used by the exact fallback path.
    """
    network = model_state.network
    pred = _predictor(network)
    if network.losses.speed_dependent or len(network.boundary_names) > 1:
        speed, amb = _held_inputs(model_state, speed_rpm, ambient_temp_c)
        return pred.max_constant_current_a(
            model_state.temps_c, coolant_temp_c, horizon_s, t_max_c, i_upper_a,
            i_guess_a=i_guess_a, speed_rpm=speed, ambient_temp_c=amb,
        )
    return pred.max_constant_current_a(
        model_state.temps_c, coolant_temp_c, horizon_s, t_max_c, i_upper_a, i_guess_a=i_guess_a
    )


def prepare_horizons(
    model_state: ModelState, horizons_s: Iterable[float], i_upper_a: float = 2000.0
) -> None:
    """Build the horizon tables now (call at start-up so no control tick pays for it)."""
    pred = _predictor(model_state.network)
    for horizon in horizons_s:
        pred.table(horizon, i_upper_a)
