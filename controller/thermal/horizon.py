"""Precomputed horizon tables: the fast path of the thermal current-limit predictor.

At a constant current the network is linear with the effective matrix ``M(s) = L - s diag(b)``,
``s = I_rms^2`` (copper-loss temperature feedback). For a fixed horizon H, every node temperature at
every checked instant ``t_j = H j / J`` is an affine function of the present state::

    T_i(t_j; s) = K(s)[j, i, :] · (T_0, ..., T_{n-1}, T_coolant, 1)

``K(s)`` is smooth in s. :class:`HorizonTable` computes K exactly (symmetric eigendecomposition) on
a grid of s values once per (network, horizon), refined until piecewise-cubic Lagrange
interpolation of K in s is within ``tol_k`` of the exact value for every state whose temperatures
lie in ``[t_low_c, t_high_c]`` (checked at 1/4, 1/2 and 3/4 of every interval). A query is then two
small matrix-vector products, a bracket on the grid and a few regula-falsi steps on the
interpolated peak: no eigendecomposition per call.

The grid stops at the first s where even the coldest admissible state (every node and the coolant
at ``t_low_c``) exceeds ``t_high_c`` within the horizon; larger currents can never be the answer
for a limit ``t_max_c < t_high_c``. Inputs outside the envelope are reported by
:meth:`HorizonTable.covers` so the caller can use the exact (slow) path.

Losses beyond copper, by superposition (speed held constant over the horizon): the AC copper factor
only rescales the copper source, ``s = I^2 (1 + k_ac f^2)`` (the table is indexed by that
effective s, built up to ``i_upper^2 (1 + k_ac f_max^2)``); the iron loss ``P_fe`` is a constant
heat input with a fixed distribution over the nodes, so it adds one column to K (the response per W
of iron loss); an ambient boundary adds one column like the coolant. The state vector becomes
``(T_0..T_{n-1}, T_coolant[, T_ambient], 1[, P_fe])``; the system stays linear in all of these, and
the interpolation check covers the new columns (iron column weighted by the largest iron loss of
the envelope, at ``speed_max_rpm``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from controller.errors import ConfigError
from controller.thermal.crossing import lagrange_weights, scalar_crossing
from controller.thermal.lptn import FloatArray, ThermalNetwork, modal_decomposition

#: Instants checked over the horizon, as fractions of H (the peak need not be at the end).
N_INSTANTS = 24
#: Hard cap on the number of grid points (memory: n_points * N_INSTANTS * n * (n + 2) floats).
MAX_POINTS = 400


def instants_s(horizon_s: float, n_instants: int = N_INSTANTS) -> FloatArray:
    """The checked instants [s]: H k / n for k = 1..n (the last one is the horizon's end)."""
    return horizon_s * np.arange(1, n_instants + 1, dtype=np.float64) / n_instants


def n_columns(network: ThermalNetwork) -> int:
    """Columns of K: n node temperatures, one per boundary, the constant, the iron loss (if any)."""
    iron = 1 if network.losses.iron_share else 0
    return network.n_nodes + len(network.boundary_names) + 1 + iron


def exact_coefficients(network: ThermalNetwork, i2_a2: float, times_s: FloatArray) -> FloatArray:
    """K(s) for ``s = i2_a2`` [A^2] (copper-heating: I^2 (1 + k_ac f^2)): shape
    (len(times), n, n_columns), exact closed form.

    ``T_i(t_j) = K[j, i, :n] · T_0 + K[j, i, n] T_coolant [+ K[j, i, n+1] T_ambient] + K[j, i, c]
    [+ K[j, i, c+1] P_fe]`` (c the constant's column, P_fe the network's iron loss [W]). Above the
    runaway current and for long horizons entries may be huge or infinite (never NaN).
    """
    n = network.n_nodes
    nb = len(network.boundary_names)
    lap = network.laplacian_w_k()
    a, b = network.copper_coefficients()
    gb = network.boundary_matrix_w_k()
    c_inv = 1.0 / np.asarray(network.capacitance_j_k)
    share = network.losses.iron_share
    modal = modal_decomposition(network.capacitance_j_k, lap - i2_a2 * np.diag(b))
    x = np.multiply.outer(times_s, modal.lam_1_s)  # (J, n)
    with np.errstate(over="ignore", invalid="ignore"):
        e = np.exp(x)
        small = np.abs(x) < 1e-8
        safe = np.where(small, 1.0, modal.lam_1_s[None, :])
        f1 = np.where(small, times_s[:, None] * (1.0 + 0.5 * x), np.expm1(x) / safe)
        phi = np.einsum("ik,jk,kl->jil", modal.v, e, modal.w)  # (J, n, n)
        gam = np.einsum("ik,jk,kl->jil", modal.v, f1, modal.w)  # ∫ exp(A τ) dτ
        out = np.empty((times_s.size, n, n_columns(network)))
        out[:, :, :n] = phi
        for k in range(nb):
            out[:, :, n + k] = gam @ (c_inv * gb[:, k])
        out[:, :, n + nb] = gam @ (c_inv * a) * i2_a2
        if share:
            out[:, :, n + nb + 1] = gam @ (c_inv * np.asarray(share))
    out[~np.isfinite(out)] = np.inf
    return out


class HorizonTable:
    """Grid of exact coefficient tensors K(s) for one network and horizon (see module docstring).

    ``i_upper_a``: the largest current the table answers [A RMS]. ``tol_k``: interpolation error
    bound [K] for states in ``[t_low_c, t_high_c]`` and speeds up to ``speed_max_rpm`` [rpm]
    (speed matters only for networks with speed-dependent losses).
    """

    def __init__(
        self,
        network: ThermalNetwork,
        horizon_s: float,
        i_upper_a: float = 2000.0,
        tol_k: float = 0.02,
        t_low_c: float = -50.0,
        t_high_c: float = 400.0,
        n_instants: int = N_INSTANTS,
        speed_max_rpm: float = 12000.0,
    ) -> None:
        if not (horizon_s > 0.0 and math.isfinite(horizon_s)):
            raise ConfigError(f"thermal predictor: horizon must be > 0 s, got {horizon_s}")
        if not (i_upper_a > 0.0 and math.isfinite(i_upper_a)):
            raise ConfigError(f"thermal predictor: i_upper_a must be > 0 A, got {i_upper_a}")
        self.network = network
        self.horizon_s = float(horizon_s)
        self.i_upper_a = float(i_upper_a)
        self.tol_k = tol_k
        self.t_low_c = t_low_c
        self.t_high_c = t_high_c
        self.n = network.n_nodes
        self.times_s = instants_s(self.horizon_s, n_instants)
        lo = network.losses
        self.speed_max_rpm = float(speed_max_rpm)
        #: Largest AC copper factor and network iron loss [W] of the envelope (at speed_max_rpm).
        self.ac_max = lo.ac_factor(speed_max_rpm)
        self.iron_max_w = lo.iron_loss_w(speed_max_rpm) if lo.iron_share else 0.0
        self.s_top_a2 = self.i_upper_a**2 * self.ac_max
        self.n_boundaries = len(network.boundary_names)
        ncol = n_columns(network)
        c_const = self.n + self.n_boundaries
        self._scale = np.full(ncol, max(abs(t_low_c), abs(t_high_c)))
        self._scale[c_const] = 1.0
        self._cold = np.full(ncol, t_low_c)
        self._cold[c_const] = 1.0
        if ncol > c_const + 1:  # iron column: worst case the envelope's largest iron loss; cold: 0
            self._scale[c_const + 1] = self.iron_max_w
            self._cold[c_const + 1] = 0.0
        s_pts, k_pts = self._build()
        self.s_a2: tuple[float, ...] = tuple(s_pts)
        #: True when the grid reaches s_top (else it ends where the coldest state is too hot).
        self.reaches_upper = s_pts[-1] >= self.s_top_a2
        m = len(s_pts)
        jn = n_instants * self.n
        full = np.stack(k_pts)  # (M, J, n, n + 2)
        self._full = np.ascontiguousarray(full.reshape(m, jn, ncol))
        self._end = np.ascontiguousarray(full[:, -1, :, :].reshape(m * self.n, ncol))
        self._m = m
        self._stencil = tuple(min(max(k - 1, 0), m - 4) for k in range(m - 1))
        # Per-interval stencil data: nodes and the (4, J n, n + 2) block, contiguous.
        self._blocks = tuple(
            np.ascontiguousarray(self._full[st : st + 4].reshape(4 * jn, ncol))
            for st in range(max(m - 3, 1))
        )
        self._jn = jn

    # --- construction ---------------------------------------------------------------------

    def _coef(self, s: float) -> FloatArray:
        return exact_coefficients(self.network, s, self.times_s)

    def _too_hot(self, k: FloatArray) -> bool:
        """The coldest admissible state already exceeds t_high_c somewhere within the horizon."""
        with np.errstate(invalid="ignore", over="ignore"):
            peak = float(np.max(k @ self._cold))
        return not peak < self.t_high_c

    def _interp(self, s_pts: list[float], k_pts: list[FloatArray], k: int, s: float) -> FloatArray:
        st = min(max(k - 1, 0), len(s_pts) - 4)
        w = lagrange_weights(s_pts[st : st + 4], s)
        return w[0] * k_pts[st] + w[1] * k_pts[st + 1] + w[2] * k_pts[st + 2] + w[3] * k_pts[st + 3]

    def _build(self) -> tuple[list[float], list[FloatArray]]:
        s_top = self.s_top_a2
        s_pts: list[float] = []
        k_pts: list[FloatArray] = []
        for frac in np.linspace(0.0, 1.0, 17):
            s = float(s_top * frac * frac)
            coef = self._coef(s)
            s_pts.append(s)
            k_pts.append(coef)
            if self._too_hot(coef):
                break
        while True:
            if len(s_pts) < 4:
                inserts = [(k, 0.5 * (s_pts[k] + s_pts[k + 1])) for k in range(len(s_pts) - 1)]
            else:
                inserts = []
                for k in range(len(s_pts) - 1):
                    lo, hi = s_pts[k], s_pts[k + 1]
                    for frac in (0.25, 0.5, 0.75):
                        s = lo + frac * (hi - lo)
                        exact = self._coef(s)
                        with np.errstate(invalid="ignore", over="ignore"):
                            err = np.abs(self._interp(s_pts, k_pts, k, s) - exact) @ self._scale
                        if not float(np.max(err)) <= self.tol_k:
                            inserts.append((k, 0.5 * (lo + hi)))
                            break
            if not inserts:
                return s_pts, k_pts
            if len(s_pts) + len(inserts) > MAX_POINTS:
                raise ConfigError(
                    f"thermal predictor: horizon table for H = {self.horizon_s:g} s needs more "
                    f"than {MAX_POINTS} grid points (tolerance {self.tol_k:g} K)"
                )
            for k, s in reversed(inserts):
                s_pts.insert(k + 1, s)
                k_pts.insert(k + 1, self._coef(s))
            # drop everything past the first grid point that is too hot even for a cold state
            for idx, k_arr in enumerate(k_pts):
                if self._too_hot(k_arr):
                    del s_pts[idx + 1 :], k_pts[idx + 1 :]
                    break

    # --- queries ----------------------------------------------------------------------------

    @property
    def n_points(self) -> int:
        """Number of grid points."""
        return self._m

    def interpolated_coefficients(self, i2_a2: float) -> FloatArray:
        """K(s) by the table's cubic interpolation, shape (J, n, n + 2) (for checks and tests)."""
        if not 0.0 <= i2_a2 <= self.s_a2[-1]:
            raise ConfigError(f"thermal predictor: I^2 = {i2_a2:g} A^2 is outside the table")
        k = min(int(np.searchsorted(self.s_a2, i2_a2, side="right")) - 1, self._m - 2)
        st = self._stencil[k]
        w = lagrange_weights(self.s_a2[st : st + 4], i2_a2)
        block = self._full[st : st + 4]
        out = w[0] * block[0] + w[1] * block[1] + w[2] * block[2] + w[3] * block[3]
        return np.asarray(out.reshape(self.times_s.size, self.n, -1), dtype=float)

    def covers(
        self,
        temps_c: Sequence[float] | FloatArray,
        coolant_temp_c: float,
        t_max_c: float,
        speed_rpm: float = 0.0,
        ambient_temp_c: float = 25.0,
    ) -> bool:
        """True when the state, coolant, speed, ambient and limit lie inside the table's verified
        envelope."""
        lo, hi = self.t_low_c, self.t_high_c
        return (
            lo <= min(temps_c)
            and max(temps_c) <= hi
            and lo <= coolant_temp_c <= hi
            and lo <= t_max_c < hi
            and abs(speed_rpm) <= self.speed_max_rpm
            and (self.n_boundaries == 1 or lo <= ambient_temp_c <= hi)
        )

    def max_constant_current_a(
        self,
        temps_c: Sequence[float] | FloatArray,
        coolant_temp_c: float,
        t_max_c: float,
        speed_rpm: float = 0.0,
        ambient_temp_c: float = 25.0,
    ) -> float | None:
        """Largest constant I_rms [A] (<= i_upper_a) keeping every node <= t_max_c at the checked
        instants with ``speed_rpm`` held, or None when the answer lies outside the table (use the
        exact path). Assumes :meth:`covers`."""
        s = self._max_s(temps_c, coolant_temp_c, t_max_c, speed_rpm, ambient_temp_c)
        if s is None:
            return None
        ac = self.network.losses.ac_factor(speed_rpm)
        return min(math.sqrt(s / ac), self.i_upper_a)

    def _max_s(
        self,
        temps_c: Sequence[float] | FloatArray,
        coolant_temp_c: float,
        t_max_c: float,
        speed_rpm: float,
        ambient_temp_c: float,
    ) -> float | None:
        """The largest copper-heating s = I^2 (1 + k_ac f^2) [A^2] (<= s_top), or None."""
        if self.n_boundaries == 1 and not self.iron_max_w:
            u = np.array((*temps_c, coolant_temp_c, 1.0))
        else:
            extra: tuple[float, ...] = (
                (self.network.losses.iron_loss_w(speed_rpm),) if self.iron_max_w else ()
            )
            amb: tuple[float, ...] = (ambient_temp_c,) if self.n_boundaries > 1 else ()
            u = np.array((*temps_c, coolant_temp_c, *amb, 1.0, *extra))
        jn = self._jn
        ends = (self._end @ u).reshape(self._m, self.n).max(axis=1)
        over = ends > t_max_c
        if not over.any():
            if not self.reaches_upper:
                return None
            top = self._m - 1
            if float((self._full[top] @ u).max()) <= t_max_c:
                return self.s_a2[top]
            hi_idx = top
        else:
            hi_idx = int(over.argmax())
        # the peak over the horizon is >= the end value: walk down until the lower point is safe
        lo_idx = hi_idx - 1
        while lo_idx >= 0 and float((self._full[lo_idx] @ u).max()) > t_max_c:
            hi_idx, lo_idx = lo_idx, lo_idx - 1
        if lo_idx < 0:
            return 0.0
        st = self._stencil[lo_idx]
        y = (self._blocks[st] @ u).reshape(4, jn)
        nodes = self.s_a2[st : st + 4]
        lo, hi = self.s_a2[lo_idx], self.s_a2[hi_idx]
        row_hi = y[hi_idx - st]
        # The binding (node, instant) is the first to cross t_max_c. Solve the crossing of the row
        # hottest at the upper end on its scalar interpolant, check the whole set there, and
        # shrink the bracket to the crossing if another row is already above the limit.
        for _ in range(4 * jn):
            r = int(row_hi.argmax())
            v = (float(y[0, r]), float(y[1, r]), float(y[2, r]), float(y[3, r]))
            s_root = scalar_crossing(nodes, v, lo, hi, t_max_c)
            w = np.array(lagrange_weights(nodes, s_root))
            row_hi = w @ y
            if float(row_hi.max()) <= t_max_c + 1e-3:
                return s_root
            hi = s_root
        return lo  # pragma: no cover - the loop always settles well before this
