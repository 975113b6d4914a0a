"""The SoC EKF expressed with filterpy's ExtendedKalmanFilter (reference for tests and benchmark).

Same model and noises as ``controller.battery.ekf.SocEkf``, extensions included (the sensor
correction and current lag, the open-loop hysteresis and surface-concentration states (the OCV
at the surface SoC), the charge ramp's SoC term in the Jacobian, ΔV in the measurement and its
R0 Jacobian term, and the charge-transfer branch currents, carried as filterpy's control input
B·u with u = 1: the input is nonlinear in the current, the transition F stays linear) and the
measurement noise that follows the cell's model-error term; with ``model_error_bias_tau_s`` > 0
the state is augmented with the Gauss–Markov bias b as its last entry (F = a, Q = σ_b²(1 − a²),
H = +1); open-loop branches with an initial variance are Schmidt consider states (their gain
rows set to zero, the covariance in Joseph form). filterpy imports scipy, so it is
imported inside the constructor only; the runtime uses ``SocEkf`` (see bench.py for the timing).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from controller.battery.ekf import (
    EkfSettings,
    check_slow_branch_sigma,
    measurement_tables,
    open_loop_branches,
)
from controller.battery.extension_state import ExtensionState
from controller.battery.params import CellParameters
from controller.errors import DataError


class FilterpySocEkf:
    """filterpy EKF with x = [soc, v_rc...], F/B/Q rebuilt every step; same ``step`` signature."""

    def __init__(self, params: CellParameters, settings: EkfSettings, soc0: float) -> None:
        from filterpy.kalman import ExtendedKalmanFilter

        n = 1 + params.n_rc
        self.params = params
        self.settings = settings
        for key in ("model_error_noise_scale", "model_error_bias_tau_s"):
            if getattr(settings, key) > 0.0 and params.voltage_margin is None:
                raise DataError(f"cell parameters '{params.name}': ekf {key} > 0 needs the "
                                "file's voltage_margin (its model-error term)")
        check_slow_branch_sigma(params, settings)
        self._bias = settings.model_error_bias_tau_s > 0.0
        self._bias_fresh = True
        n_rc = n - 1
        n += 1 if self._bias else 0
        self.n = n
        self.kf: Any = ExtendedKalmanFilter(dim_x=n, dim_z=1)
        self.kf.x = np.zeros((n, 1))
        self.kf.x[0, 0] = soc0
        slow = open_loop_branches(params, settings.slow_branch_tau_s)
        self._closed = [0.0 if s else 1.0 for s in slow]
        var_slow = settings.initial_slow_sigma_v**2
        self.kf.P = np.diag(
            [settings.initial_soc_sigma**2]
            + [settings.initial_rc_sigma_v**2 if c else var_slow for c in self._closed]
            + [0.0] * (n - 1 - n_rc)
        )
        #: the consider (never corrected) states: open-loop branches with a variance
        self._consider = np.array([False] + [not c and var_slow > 0.0 for c in self._closed]
                                  + [False] * (n - 1 - n_rc))
        self.kf.R = np.array([[settings.voltage_noise_v**2]])
        self.nis = math.nan
        self._ext = None if params.extensions is None else ExtensionState(params.extensions)
        self._since_update_s = math.inf

    @property
    def soc(self) -> float:
        """SoC estimate [fraction]."""
        return float(self.kf.x[0, 0])

    @property
    def v_rc_v(self) -> list[float]:
        """RC voltage estimates [V]."""
        return [float(v) for v in self.kf.x[1:1 + self.params.n_rc, 0]]

    @property
    def bias_v(self) -> float:
        """Model-error bias estimate [V] (0 without the bias state)."""
        return float(self.kf.x[-1, 0]) if self._bias else 0.0

    @property
    def covariance(self) -> np.ndarray:
        """State covariance."""
        return np.asarray(self.kf.P)

    def _jacobian(self, x: np.ndarray, temp_c: float, current_a: float) -> np.ndarray:
        soc = float(x[0, 0])
        _, docv, r0, dr0, _ = self._tables(soc, temp_c)
        h = np.full((1, self.n), -1.0)
        h[0, 0] = docv - current_a * dr0
        if self._bias:
            h[0, -1] = 1.0
        if self._ext is not None:
            h[0, 0] += self._ext.d_extra_voltage_d_r0(current_a, r0, temp_c, soc) * dr0
            h[0, 0] += self._ext.d_extra_voltage_d_soc(current_a, r0, soc)
        return h

    def _hx(self, x: np.ndarray, temp_c: float, current_a: float) -> np.ndarray:
        soc = float(x[0, 0])
        ocv, _, r0, _, _ = self._tables(soc, temp_c)
        n_rc = self.params.n_rc
        v = ocv - r0 * current_a - float(np.sum(x[1:1 + n_rc, 0]))
        if self._bias:
            v += float(x[-1, 0])
        if self._ext is not None:
            v += self._ext.extra_voltage(current_a, r0, temp_c, soc)
        return np.array([[v]])

    def _tables(self, soc: float, temp_c: float) -> tuple[float, float, float, float, bool]:
        """The measurement tables, the OCV at the surface SoC (the state is open loop)."""
        p = self.params
        dz = 0.0 if self._ext is None else self._ext.surface_drop
        return measurement_tables(p.ocv_v, p.r0_ohm, soc, temp_c, dz)

    def step(
        self,
        current_a: float,
        voltage_v: float,
        temp_c: float,
        dt_s: float,
        voltage_valid: bool = True,
    ) -> None:
        """filterpy predict(u=current) then update(z) unless the measurement is invalid."""
        p = self.params
        kf = self.kf
        soc = float(kf.x[0, 0])
        q_ah = p.capacity_ah(temp_c)
        ext = self._ext
        n_ct = 0
        if ext is not None:
            current_a = ext.cell_current(current_a, dt_s)
            ext.step(current_a, dt_s, q_ah, temp_c)
            n_ct = ext.ct_branches
        f = np.eye(self.n)
        b = np.zeros((self.n, 1))  # the whole input term, u = 1
        b[0, 0] = -dt_s / (3600.0 * q_ah) * current_a
        for k in range(p.n_rc):
            tau = p.tau_rc_s[k](soc, temp_c)
            r = p.r_rc_ohm[k](soc, temp_c)
            f[k + 1, k + 1] = math.exp(-dt_s / tau)
            i_k = current_a if ext is None or k >= n_ct else ext.branch_current(current_a, r,
                                                                                  temp_c)
            b[k + 1, 0] = -r * math.expm1(-dt_s / tau) * i_k
        kf.F = f
        kf.B = b
        q = [self.settings.soc_process_noise**2 * dt_s] + [
            self.settings.rc_process_noise_v**2 * dt_s * c for c in self._closed]
        if self._bias and p.voltage_margin is not None:
            # the Gauss–Markov bias: σ_b at the prior SoC, exact discretisation
            sigma_b = p.voltage_margin.model_error_v[0](soc, temp_c)
            if self._bias_fresh:
                kf.P[-1, -1] = sigma_b**2
                self._bias_fresh = False
            a = math.exp(-dt_s / self.settings.model_error_bias_tau_s)
            f[-1, -1] = a
            q.append(sigma_b**2 * (1.0 - a * a))
        kf.Q = np.diag(q)
        kf.predict(u=1.0)
        if self.settings.measurement_interval_s > 0.0:
            self._since_update_s += dt_s
            if voltage_valid:
                if self._since_update_s + 0.5 * dt_s < self.settings.measurement_interval_s:
                    voltage_valid = False
                else:
                    self._since_update_s = 0.0
        if not voltage_valid:
            self.nis = math.nan
            return
        scale = self.settings.model_error_noise_scale
        if scale > 0.0 and p.voltage_margin is not None:
            # R follows the model's error at the prior SoC (shortest horizon)
            e = scale * p.voltage_margin.model_error_v[0](float(kf.x[0, 0]), temp_c)
            kf.R = np.array([[self.settings.voltage_noise_v**2 + e * e]])
        if self._consider.any():
            self._consider_update(voltage_v, temp_c, current_a)
            return
        kf.update(
            np.array([[voltage_v]]),
            self._jacobian,
            self._hx,
            args=(temp_c, current_a),
            hx_args=(temp_c, current_a),
        )
        self.nis = float(kf.y[0, 0] ** 2 / kf.S[0, 0])

    def _consider_update(self, voltage_v: float, temp_c: float, current_a: float) -> None:
        """The Schmidt update: the optimal gain with the consider states' rows set to zero,
        P = (I − K H) P (I − K H)ᵀ + K R Kᵀ (Joseph form, valid for any gain)."""
        kf = self.kf
        h = self._jacobian(kf.x, temp_c, current_a)
        s = float((h @ kf.P @ h.T)[0, 0] + kf.R[0, 0])
        k = kf.P @ h.T / s
        k[self._consider, 0] = 0.0
        y = voltage_v - float(self._hx(kf.x, temp_c, current_a)[0, 0])
        kf.x = kf.x + k * y
        ikh = np.eye(self.n) - k @ h
        kf.P = ikh @ kf.P @ ikh.T + k @ kf.R @ k.T
        self.nis = y * y / s
