"""Extended Kalman filter for SoC: state [soc, v_rc_1, (v_rc_2)], measurement terminal voltage.

Same model as ``ecm.EcmCell`` (exact ZOH). Prediction is linear in the state for frozen
parameters: x⁺ = F x + B i with F = diag(1, e^(−Δt/τ_j)), B = (−Δt/(3600 Q), R_j(1 − e^(−Δt/τ_j)));
the parameters are evaluated at the prior SoC (their SoC dependence is not linearised into F).
Measurement h(x) = OCV(soc, T) − R0(soc, T) i − Σ v_j, Jacobian H = (dOCV/dSoC − i dR0/dSoC, −1, …);
beyond the OCV table's SoC edges the OCV is extended linearly (see ``measurement_tables``).
Process noise is a random walk per second: Q = diag(σ_soc², σ_rc², …) · Δt; R = σ_v², plus, with
``model_error_noise_scale`` c > 0, the model's own error at the prior SoC and temperature:
R = σ_v² + (c · σ_model(soc, T))², σ_model the cell file's calibrated model-error term
(``voltage_margin``) at its shortest horizon (the model error is correlated in time, so c > 1
counts it as fewer independent samples): where the model is known to be off (the
end-of-discharge knee, the cold), the filter leans on the coulomb count instead of following
the model's bias.
With ``model_error_bias_tau_s`` τ_b > 0 the model's error is coloured instead of white: the state
is augmented with a first-order Gauss–Markov voltage bias b, y = h(x) + b + v, ḃ = −b/τ_b + w,
stationary σ_b(soc, T) = the same σ_model (shortest horizon), discretised exactly (b⁺ = a b,
var⁺ = a² var + σ_b² (1 − a²), a = e^(−Δt/τ_b)); b starts at 0 with variance σ_b² at each
(re)start. b lives beside ``x`` (``bias_v``, its covariances in ``_pb``), so ``x`` stays
[soc, v_rc…] and the filter with τ_b = 0 is unchanged.
Open-loop branches are Schmidt "consider" states: never corrected by the measurement, their
variance carried (``initial_slow_sigma_v`` at a (re)start, no process noise), their covariance
with the estimated states updated, so the SoC σ includes what the slow state's unknown voltage
leaves open; with ``initial_slow_sigma_v`` = 0 their covariance stays 0 and nothing changes.
With ``measurement_interval_s`` > 0 only one voltage sample per interval is fused (the others
predict only): decimation to the model error's correlation time, the other remedy for
correlated measurement error.
The update uses P − (P Hᵀ)(P Hᵀ)ᵀ / S, algebraically equal to filterpy's Joseph form with the
optimal gain; ``tests/test_battery_ekf.py`` shows it matches filterpy's ExtendedKalmanFilter.
NIS = y² / S (chi-square with 1 dof when the filter is consistent) is the health signal.
Plain Python floats only: no numpy on the per-tick path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.battery.extension_state import ExtensionState
from controller.battery.params import CellParameters
from controller.battery.tables import Table2D, stack_if_shared
from controller.errors import DataError

_SECONDS_PER_HOUR = 3600.0

#: Default of ``EkfSettings.slow_branch_tau_s`` [s]: an RC branch whose time constant is at least
#: this everywhere in its table is propagated open loop (zero initial and process covariance,
#: hence zero Kalman gain): a slow-diffusion branch (τ 10³–10⁴ s) is a deterministic low-pass of
#: the current history that the terminal voltage cannot separate from a SoC error within minutes,
#: so fusing it would let it soak up the voltage offset of a wrong SoC for hours. It starts at 0 V
#: (the cell rested before key-on).
SLOW_BRANCH_TAU_S = 1000.0


def open_loop_branches(
    params: CellParameters, slow_branch_tau_s: float = SLOW_BRANCH_TAU_S
) -> tuple[bool, ...]:
    """Per RC branch: whether the EKF propagates it open loop (τ ≥ ``slow_branch_tau_s``)."""
    return tuple(float(t.values.min()) >= slow_branch_tau_s for t in params.tau_rc_s)


def check_slow_branch_sigma(params: CellParameters, settings: EkfSettings) -> None:
    """A DataError when ``initial_slow_sigma_v`` > 0 has no open-loop branch to act on."""
    if settings.initial_slow_sigma_v > 0.0 and not any(
            open_loop_branches(params, settings.slow_branch_tau_s)):
        raise DataError(
            f"cell parameters '{params.name}': ekf initial_slow_sigma_v > 0 has no branch to act "
            f"on (none has τ ≥ slow_branch_tau_s = {settings.slow_branch_tau_s:g} s); set it to "
            "0 or use a cell file with a slow branch")


def measurement_tables(
    ocv_t: Table2D, r0_t: Table2D, soc: float, temp_c: float, surface_drop: float = 0.0
) -> tuple[float, float, float, float, bool]:
    """(OCV, dOCV/dSoC, R0, dR0/dSoC, extrapolating) for the EKF measurement model.

    Inside the SoC grid: the bilinear tables and their segment slopes. Beyond the SoC edges the
    OCV is extended linearly with the edge slope (so h(x) and its Jacobian stay consistent and an
    estimate outside the grid is pulled back), while R0 stays clamped (slope 0). Temperature is
    clamped. The OCV (and its slope) is taken at the surface SoC ``soc − surface_drop`` (the
    surface-concentration state, open loop: ∂(z − Δz)/∂z = 1), R0 at ``soc``.
    """
    s_ocv = soc - surface_drop
    ocv, docv, flag = ocv_t.value_slope(s_ocv, temp_c)
    r0, dr0, fr = r0_t.value_slope(soc, temp_c)
    if flag or fr:
        lo, hi = ocv_t.soc_min, ocv_t.soc_max
        if s_ocv < lo:
            ocv += docv * (s_ocv - lo)
        elif s_ocv > hi:
            ocv += docv * (s_ocv - hi)
        if soc < r0_t.soc_min or soc > r0_t.soc_max:
            dr0 = 0.0
        flag = True
    return ocv, docv, r0, dr0, flag


def _model_error_table(params: CellParameters, key: str, value: float) -> Table2D | None:
    """The cell file's model-error table at its shortest horizon [V] when the setting ``key``
    is on (``value`` > 0), else None; a DataError when the file has no model-error term."""
    if value <= 0.0:
        return None
    if params.voltage_margin is None:
        raise DataError(
            f"cell parameters '{params.name}': ekf {key} > 0 needs the file's voltage_margin "
            "(its model-error term); set it to 0 or use a cell file with one")
    return params.voltage_margin.model_error_v[0]


@dataclass(frozen=True)
class EkfSettings:
    """Noise settings (from config).

    soc_process_noise: SoC random-walk density [fraction/√s]; rc_process_noise_v: RC-voltage
    random-walk density [V/√s]; voltage_noise_v: terminal-voltage measurement σ [V];
    initial_soc_sigma: initial SoC σ [fraction]; initial_rc_sigma_v: initial RC-voltage σ [V];
    slow_branch_tau_s: branches this slow are open loop [s]; model_error_noise_scale: factor c
    on the cell's model-error term added to R (0: R = σ_v² alone); model_error_bias_tau_s:
    correlation time τ_b of the model-error bias state [s] (0: no bias state);
    initial_slow_sigma_v: σ of an open-loop branch's voltage at a (re)start [V] (0: known to be
    0 V, the cell rested); measurement_interval_s: a voltage sample is fused only when at least
    this long has passed since the last fused one [s] (0: every sample).
    """

    soc_process_noise: float
    rc_process_noise_v: float
    voltage_noise_v: float
    initial_soc_sigma: float
    initial_rc_sigma_v: float
    slow_branch_tau_s: float = SLOW_BRANCH_TAU_S
    model_error_noise_scale: float = 0.0
    model_error_bias_tau_s: float = 0.0
    initial_slow_sigma_v: float = 0.0
    measurement_interval_s: float = 0.0

    def __post_init__(self) -> None:
        for key in ("soc_process_noise", "rc_process_noise_v", "initial_rc_sigma_v",
                    "model_error_noise_scale", "model_error_bias_tau_s", "initial_slow_sigma_v",
                    "measurement_interval_s"):
            value = getattr(self, key)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{key} must be a finite number >= 0, got {value!r}")
        for key in ("voltage_noise_v", "initial_soc_sigma", "slow_branch_tau_s"):
            value = getattr(self, key)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{key} must be a finite number > 0, got {value!r}")


class SocEkf:
    """Hand-written plain-float EKF (see module docstring for the equations).

    After each ``step``: ``soc`` [fraction], ``soc_sigma`` [fraction], ``v_rc_v`` [V],
    ``ocv_v`` (OCV at the posterior SoC) [V], ``innovation_v`` [V], ``innovation_sigma_v`` (√S)
    [V], ``nis`` (nan when the update was skipped), ``extrapolating`` (a table was clamped),
    ``bias_v`` (the model-error bias state [V], 0 without it).
    """

    __slots__ = (
        "_bias_fresh",
        "_bias_table",
        "_bias_tau_s",
        "_cap",
        "_ext",
        "_generic",
        "_interval_s",
        "_n",
        "_ocv",
        "_open_loop",
        "_pb",
        "_pu",
        "_q_rc",
        "_q_soc",
        "_r",
        "_r0",
        "_r_meas",
        "_r_model",
        "_r_model_scale",
        "_rc_stack",
        "_since_update_s",
        "_tau",
        "_temp_c",
        "_tri",
        "_work_f",
        "_work_h",
        "_work_ph",
        "bias_v",
        "extrapolating",
        "innovation_sigma_v",
        "innovation_v",
        "n_rejected",
        "n_skipped",
        "n_updates",
        "nis",
        "params",
        "settings",
        "x",
    )

    def __init__(self, params: CellParameters, settings: EkfSettings, soc0: float) -> None:
        if params.n_rc > 3:
            raise DataError(f"cell parameters '{params.name}': SocEkf supports n_rc = 1, 2 or "
                            f"3, got n_rc = {params.n_rc}")
        self.params = params
        self.settings = settings
        # extensions (extensions.py): the sensor correction and ΔV enter the prediction and the
        # measurement; the hysteresis state is a deterministic function of the current history
        # (propagated open loop, not estimated)
        self._ext = None if params.extensions is None else ExtensionState(params.extensions)
        self._n = 1 + params.n_rc
        self._cap = params.capacity_ah
        self._ocv = params.ocv_v
        self._r0 = params.r0_ohm
        self._r = params.r_rc_ohm
        self._tau = params.tau_rc_s
        rc = self._r + self._tau
        self._rc_stack = stack_if_shared(rc)
        #: per state: True for an RC branch propagated open loop (never for SoC)
        self._open_loop = (False, *open_loop_branches(params, settings.slow_branch_tau_s))
        check_slow_branch_sigma(params, settings)
        #: 3 branches or an open-loop branch: the looped filter (the unrolled paths fuse all)
        self._generic = self._n == 4 or any(self._open_loop)
        self._temp_c = math.nan
        self._q_soc = settings.soc_process_noise**2
        self._q_rc = settings.rc_process_noise_v**2
        self._r_meas = settings.voltage_noise_v**2
        #: σ_model(soc, T) at the shortest horizon [V] when R follows the model error, else None
        self._r_model_scale = settings.model_error_noise_scale
        self._r_model = _model_error_table(params, "model_error_noise_scale",
                                           self._r_model_scale)
        #: σ_b(soc, T) of the model-error bias state [V] (the shortest horizon's model error), or
        #: None without the bias state
        self._bias_tau_s = settings.model_error_bias_tau_s
        self._bias_table = _model_error_table(params, "model_error_bias_tau_s", self._bias_tau_s)
        #: model-error bias b [V] (measured − model): 0 without the bias state
        self.bias_v = 0.0
        #: covariance of b with each state, then var(b) [V², V·fraction]
        self._pb: list[float] = [0.0] * (self._n + 1)
        self._bias_fresh = True
        self._interval_s = settings.measurement_interval_s
        self._since_update_s = math.inf
        self.x: list[float] = []
        self._pu: list[float] = []  # upper triangle of P, row by row
        n = self._n
        #: the general path's index of P[i][j] in ``_pu`` at i·n + j (either triangle), and its
        #: work lists (F's diagonal, H, P Hᵀ): allocated once, reused every step
        self._tri = [0] * (n * n)
        m = 0
        for i in range(n):
            for j in range(i, n):
                self._tri[i * n + j] = self._tri[j * n + i] = m
                m += 1
        self._work_f = [1.0] * n
        self._work_h = [-1.0] * n
        self._work_ph = [0.0] * n
        self.reset(soc0)

    def reset(self, soc0: float) -> None:
        """Restart at ``soc0`` with zero RC voltages and the initial covariance from settings."""
        n = self._n
        self.x = [float(soc0)] + [0.0] * (n - 1)
        s = self.settings
        var_soc = s.initial_soc_sigma**2
        var_rc = s.initial_rc_sigma_v**2
        var_slow = s.initial_slow_sigma_v**2
        # upper triangle of P row by row (n = 2: 3 values, n = 3: 6, n = 4: 10)
        self._pu = [
            (var_soc if i == 0 else (var_slow if self._open_loop[i] else var_rc)) if i == j
            else 0.0
            for i in range(n)
            for j in range(i, n)
        ]
        self.bias_v = 0.0
        for k in range(n + 1):
            self._pb[k] = 0.0
        self._bias_fresh = True  # var(b) is set to σ_b² at the first step (its T known)
        self._since_update_s = math.inf  # the first valid sample is fused
        self.nis = math.nan
        self.innovation_v = math.nan
        self.innovation_sigma_v = math.nan
        self.extrapolating = False
        self._temp_c = math.nan
        if self._ext is not None:
            self._ext.reset_dynamics()
        self.n_updates = 0
        self.n_skipped = 0
        self.n_rejected = 0

    @property
    def soc(self) -> float:
        """SoC estimate [fraction]."""
        return self.x[0]

    @property
    def ocv_v(self) -> float:
        """OCV [V] at the present SoC estimate and the last step's temperature (nan before)."""
        if math.isnan(self._temp_c):
            return math.nan
        return self._ocv(self.x[0], self._temp_c)

    @property
    def soc_sigma(self) -> float:
        """SoC standard deviation [fraction]."""
        return math.sqrt(self._pu[0])

    def widen_soc_sigma(self, delta_soc: float) -> None:
        """Add ``delta_soc`` [fraction, ≥ 0] to the SoC standard deviation: the prediction used a
        current known only to within a bias (e.g. a stand-in for a stale measurement), whose
        effect on SoC grows linearly with time rather than as a random walk."""
        if delta_soc > 0.0:
            sigma = math.sqrt(self._pu[0]) + delta_soc
            self._pu[0] = sigma * sigma

    @property
    def p(self) -> list[list[float]]:
        """State covariance as a full (symmetric) list of rows (a copy)."""
        n = self._n
        out = [[0.0] * n for _ in range(n)]
        k = 0
        for i in range(n):
            for j in range(i, n):
                out[i][j] = out[j][i] = self._pu[k]
                k += 1
        return out

    @property
    def bias_covariance(self) -> list[float]:
        """Covariances of the bias state with soc, v_rc… then its variance (a copy; zeros
        without the bias state)."""
        return list(self._pb)

    @property
    def v_rc_v(self) -> list[float]:
        """RC-branch voltage estimates [V]."""
        return self.x[1:]

    @property
    def surface_soc_drop(self) -> float:
        """Surface-SoC drop Δz [fraction] (open loop; 0 without the surface state)."""
        return 0.0 if self._ext is None else self._ext.surface_drop

    def step(
        self,
        current_a: float,
        voltage_v: float,
        temp_c: float,
        dt_s: float,
        voltage_valid: bool = True,
    ) -> None:
        """Predict over ``dt_s`` with ``current_a`` (discharge +); fuse ``voltage_v`` if valid.

        A non-finite voltage counts as invalid (predict only). A non-finite current, temperature
        or a negative/non-finite ``dt_s`` cannot be predicted with: the step is ignored (state
        unchanged, ``n_rejected`` incremented) so one bad sample never poisons the estimate.
        """
        if (
            not (math.isfinite(current_a) and math.isfinite(temp_c) and math.isfinite(dt_s))
            or dt_s < 0.0
        ):
            self.n_rejected += 1
            self.nis = math.nan
            self.innovation_v = math.nan
            self.innovation_sigma_v = math.nan
            return
        if voltage_valid and not math.isfinite(voltage_v):
            voltage_valid = False
        if self._interval_s > 0.0:  # decimated: fuse one sample per interval of time
            self._since_update_s += dt_s  # time, with or without a valid voltage
            if voltage_valid:
                if self._since_update_s + 0.5 * dt_s < self._interval_s:  # the nearest sample
                    voltage_valid = False
                else:
                    self._since_update_s = 0.0
        if self._generic:
            self._step_generic(current_a, voltage_v, temp_c, dt_s, voltage_valid)
            return
        x = self.x
        pu = self._pu
        soc = x[0]
        dt_q_soc = self._q_soc * dt_s
        dt_q_rc = self._q_rc * dt_s
        # ---- predict: x = F x + B i, P = F P Fᵀ + Q with F = diag(1, a1[, a2])
        q_ah, flag = self._cap.lookup(temp_c)
        ext = self._ext
        if ext is not None:
            current_a = ext.cell_current(current_a, dt_s)
            ext.step(current_a, dt_s, q_ah, temp_c)
        x[0] = soc - dt_s / (_SECONDS_PER_HOUR * q_ah) * current_a
        r_t = self._r
        tau_t = self._tau
        stack = self._rc_stack
        if stack is not None:
            values, fr = stack.lookup(soc, temp_c)
            if self._n == 2:
                r1, g1 = values[0], -dt_s / values[1]
            else:
                r1, r2 = values[0], values[1]
                g1, g2 = -dt_s / values[2], -dt_s / values[3]
        else:
            r1, fr = r_t[0].lookup(soc, temp_c)
            tau1, ft = tau_t[0].lookup(soc, temp_c)
            g1 = -dt_s / tau1
            fr = fr or ft
            if self._n == 3:
                r2, f2 = r_t[1].lookup(soc, temp_c)
                tau2, ft = tau_t[1].lookup(soc, temp_c)
                g2 = -dt_s / tau2
                fr = fr or f2 or ft
        flag = flag or fr
        # branch inputs: the cell current, or its charge-transfer form (extensions.py)
        u1 = u2 = current_a
        if ext is not None and ext.ct_branches > 0:
            u1 = ext.branch_current(current_a, r1, temp_c)
            if self._n == 3 and ext.ct_branches > 1:
                u2 = ext.branch_current(current_a, r2, temp_c)
        a1 = math.exp(g1)
        x[1] = a1 * x[1] - r1 * math.expm1(g1) * u1
        if self._n == 2:
            # pu = [p00, p01, p11]
            pu[0] += dt_q_soc
            pu[1] *= a1
            pu[2] = a1 * a1 * pu[2] + dt_q_rc
        else:
            a2 = math.exp(g2)
            x[2] = a2 * x[2] - r2 * math.expm1(g2) * u2
            # pu = [p00, p01, p02, p11, p12, p22]
            pu[0] += dt_q_soc
            pu[1] *= a1
            pu[2] *= a2
            pu[3] = a1 * a1 * pu[3] + dt_q_rc
            pu[4] *= a1 * a2
            pu[5] = a2 * a2 * pu[5] + dt_q_rc
        bias = self._bias_table is not None
        pb = self._pb
        if bias:
            ab = self._predict_bias(soc, temp_c, dt_s)
            pb[0] *= ab
            pb[1] *= a1 * ab
            if self._n == 3:
                pb[2] *= a2 * ab
        if not voltage_valid:
            self.nis = math.nan
            self.innovation_v = math.nan
            self.innovation_sigma_v = math.nan
            self.n_skipped += 1
            self._temp_c = temp_c
            self.extrapolating = flag
            return
        # ---- update with the scalar measurement, H = (dOCV/dSoC − i dR0/dSoC, −1[, −1])
        ocv, h, r0, fo = self._measurement(x[0], current_a, temp_c)
        r_meas = self._r_meas if self._r_model is None else self._model_r(x[0], temp_c)
        if self._n == 2:
            p00, p01, p11 = pu
            y = voltage_v - (ocv - r0 * current_a - x[1])
            k0 = h * p00 - p01  # P Hᵀ
            k1 = h * p01 - p11
            if bias:  # augmented with b: H = (h, −1, 1)
                pb0, pb1, pbb = pb
                y -= self.bias_v
                k0 += pb0
                k1 += pb1
                kb = h * pb0 - pb1 + pbb
                s = h * k0 - k1 + kb + r_meas
                self.bias_v += kb / s * y
                pb[0] = pb0 - k0 * kb / s
                pb[1] = pb1 - k1 * kb / s
                pb[2] = pbb - kb * kb / s
            else:
                s = h * k0 - k1 + r_meas
            x[0] += k0 / s * y
            x[1] += k1 / s * y
            pu[0] = p00 - k0 * k0 / s
            pu[1] = p01 - k0 * k1 / s
            pu[2] = p11 - k1 * k1 / s
        else:
            p00, p01, p02, p11, p12, p22 = pu
            y = voltage_v - (ocv - r0 * current_a - x[1] - x[2])
            k0 = h * p00 - p01 - p02  # P Hᵀ
            k1 = h * p01 - p11 - p12
            k2 = h * p02 - p12 - p22
            if bias:  # augmented with b: H = (h, −1, −1, 1)
                pb0, pb1, pb2, pbb = pb
                y -= self.bias_v
                k0 += pb0
                k1 += pb1
                k2 += pb2
                kb = h * pb0 - pb1 - pb2 + pbb
                s = h * k0 - k1 - k2 + kb + r_meas
                self.bias_v += kb / s * y
                pb[0] = pb0 - k0 * kb / s
                pb[1] = pb1 - k1 * kb / s
                pb[2] = pb2 - k2 * kb / s
                pb[3] = pbb - kb * kb / s
            else:
                s = h * k0 - k1 - k2 + r_meas
            x[0] += k0 / s * y
            x[1] += k1 / s * y
            x[2] += k2 / s * y
            pu[0] = p00 - k0 * k0 / s
            pu[1] = p01 - k0 * k1 / s
            pu[2] = p02 - k0 * k2 / s
            pu[3] = p11 - k1 * k1 / s
            pu[4] = p12 - k1 * k2 / s
            pu[5] = p22 - k2 * k2 / s
        self.innovation_v = y
        self.innovation_sigma_v = math.sqrt(s)
        self.nis = y * y / s
        self.n_updates += 1
        self._temp_c = temp_c
        self.extrapolating = flag or fo

    def _predict_bias(self, soc: float, temp_c: float, dt_s: float) -> float:
        """Propagate the bias state over ``dt_s`` (first-order Gauss–Markov, exact: b⁺ = a b,
        var⁺ = a² var + σ_b²(1 − a²), a = e^(−Δt/τ_b), σ_b at the prior SoC and ``temp_c``);
        returns a, by which the caller scales b's covariances with the other states."""
        table = self._bias_table
        if table is None:
            return 1.0
        sigma = table.value_slope(soc, temp_c)[0]
        var = sigma * sigma
        n = self._n
        pb = self._pb
        if self._bias_fresh:  # a (re)start: b unknown within its stationary spread
            pb[n] = var
            self._bias_fresh = False
        g = -2.0 * dt_s / self._bias_tau_s
        a_sq = math.exp(g)
        a = math.sqrt(a_sq)
        self.bias_v *= a
        pb[n] = a_sq * pb[n] - var * math.expm1(g)
        return a

    def _model_r(self, soc: float, temp_c: float) -> float:
        """R [V²] = σ_v² + (c · σ_model(soc, T))² (only called with the model-error term)."""
        table = self._r_model
        if table is None:
            return self._r_meas
        e = self._r_model_scale * table.value_slope(soc, temp_c)[0]
        return self._r_meas + e * e

    def _measurement(
        self, soc: float, current_a: float, temp_c: float
    ) -> tuple[float, float, float, bool]:
        """(OCV + extension ΔV [V], ∂h/∂SoC [V], R0 [Ω], extrapolating) at the prior SoC."""
        ext = self._ext
        if ext is None:
            ocv, docv, r0, dr0, flag = measurement_tables(self._ocv, self._r0, soc, temp_c)
            return ocv, docv - current_a * dr0, r0, flag
        ocv, docv, r0, dr0, flag = measurement_tables(self._ocv, self._r0, soc, temp_c,
                                                      ext.surface_drop)
        h = docv - current_a * dr0
        ocv += ext.extra_voltage(current_a, r0, temp_c, soc)
        h += (ext.d_extra_voltage_d_r0(current_a, r0, temp_c, soc) * dr0
              + ext.d_extra_voltage_d_soc(current_a, r0, soc))
        return ocv, h, r0, flag

    def _step_generic(
        self, current_a: float, voltage_v: float, temp_c: float, dt_s: float, voltage_valid: bool
    ) -> None:
        """The same filter for any n_rc, with open-loop branches (used for 3 branches and for any
        file with a slow branch): loops instead of unrolled terms, on the upper triangle of P in
        place (``_tri`` maps (i, j) to its index) and preallocated work lists, so a step builds
        no list."""
        x = self.x
        n = self._n
        pu = self._pu
        tri = self._tri
        f = self._work_f
        h = self._work_h
        ph = self._work_ph
        soc = x[0]
        q_ah, flag = self._cap.lookup(temp_c)
        ext = self._ext
        if ext is not None:
            current_a = ext.cell_current(current_a, dt_s)
            ext.step(current_a, dt_s, q_ah, temp_c)
        x[0] = soc - dt_s / (_SECONDS_PER_HOUR * q_ah) * current_a
        ct = ext if ext is not None and ext.ct_branches > 0 else None
        n_ct = 0 if ct is None else ct.ct_branches
        for k in range(n - 1):
            r, fr = self._r[k].lookup(soc, temp_c)
            tau, ft = self._tau[k].lookup(soc, temp_c)
            g = -dt_s / tau
            fk = math.exp(g)
            f[k + 1] = fk
            u = current_a if ct is None or k >= n_ct else ct.branch_current(current_a, r, temp_c)
            x[k + 1] = fk * x[k + 1] - r * math.expm1(g) * u
            flag = flag or fr or ft
        m = 0
        for i in range(n):
            fi = f[i]
            for j in range(i, n):
                pu[m] *= fi * f[j]
                m += 1
        pu[0] += self._q_soc * dt_s
        open_loop = self._open_loop
        for i in range(1, n):
            if not open_loop[i]:
                pu[tri[i * n + i]] += self._q_rc * dt_s
        bias = self._bias_table is not None
        pb = self._pb
        if bias:
            ab = self._predict_bias(soc, temp_c, dt_s)
            for i in range(n):
                pb[i] *= f[i] * ab
        if voltage_valid:
            ocv, hs, r0, fo = self._measurement(x[0], current_a, temp_c)
            h[0] = hs
            v_sum = 0.0
            for i in range(1, n):
                v_sum += x[i]
            y = voltage_v - (ocv - r0 * current_a - v_sum)
            for i in range(n):
                acc = 0.0
                for j in range(n):
                    acc += pu[tri[i * n + j]] * h[j]
                ph[i] = acc
            r_meas = self._r_meas if self._r_model is None else self._model_r(x[0], temp_c)
            kb = 0.0
            if bias:  # augmented with b: H = (h, −1, …, 1)
                y -= self.bias_v
                acc = 0.0
                for i in range(n):
                    acc += h[i] * pb[i]
                kb = acc + pb[n]
                for i in range(n):
                    ph[i] += pb[i]
            acc = 0.0
            for i in range(n):
                acc += h[i] * ph[i]
            s = acc + kb + r_meas
            # open-loop branches are "consider" states (Schmidt): never corrected, their
            # variance kept, their covariance with the estimated states updated
            for i in range(n):
                if not open_loop[i]:
                    x[i] += ph[i] / s * y
            m = 0
            for i in range(n):
                for j in range(i, n):
                    if not (open_loop[i] and open_loop[j]):
                        pu[m] -= ph[i] * ph[j] / s
                    m += 1
            if bias:
                self.bias_v += kb / s * y
                for i in range(n):
                    pb[i] -= ph[i] * kb / s
                pb[n] -= kb * kb / s
            self.innovation_v = y
            self.innovation_sigma_v = math.sqrt(s)
            self.nis = y * y / s
            self.n_updates += 1
            flag = flag or fo
        else:
            self.nis = math.nan
            self.innovation_v = math.nan
            self.innovation_sigma_v = math.nan
            self.n_skipped += 1
        self._temp_c = temp_c
        self.extrapolating = flag
