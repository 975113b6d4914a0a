"""Generic lumped-parameter thermal network (LPTN) and its exact discretisation.

Continuous model (Quilici et al. 2026, eq. 15), one equation per node i::

    C_i dT_i/dt = sum_j G_ij (T_j - T_i) + sum_b G_ib (T_b - T_i) + Q_i

with capacitances C [J/K], conductances G [W/K] between nodes and to boundary nodes b (imposed
temperatures, e.g. the coolant) and heat inputs Q [W]. In matrix form
``dT/dt = A T + B_q Q + B_b T_b`` with ``A = -C^-1 L`` (L the weighted Laplacian plus the boundary
conductances on its diagonal).

``A`` is similar to the symmetric matrix ``-C^-1/2 L C^-1/2``, so its eigenvalues are real and <= 0
and the matrix exponential is computed exactly and stably from one symmetric eigendecomposition
(numpy only, no scipy on the car). The zero-order-hold discretisation ``T[k+1] = Ad T[k] + Bd u[k]``
is exact for inputs held constant over the step and stable for any step length.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from controller.errors import ConfigError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Link:
    """A thermal conductance between two nodes (indices into ``ThermalNetwork.node_names``)."""

    a: int
    b: int
    conductance_w_k: float
    name: str = ""


@dataclass(frozen=True)
class BoundaryLink:
    """A conductance from node ``node`` to boundary ``boundary`` (index into ``boundary_names``)."""

    node: int
    boundary: int
    conductance_w_k: float
    name: str = ""


@dataclass(frozen=True)
class ExtraLosses:
    """Network-level heat beyond the copper loss (all zero: the copper-only model).

    ``f = pole_pairs |n| / 60`` [Hz] from the mechanical speed n [rpm]. Iron loss
    ``k_h f + k_e f²`` [W] enters node i as ``iron_share[i]`` of it; the copper loss of every
    winding node is multiplied by ``1 + k_ac f²``. ``ambient_temp_c`` [°C] is the temperature of a
    boundary named ``ambient`` when the caller gives none.
    """

    pole_pairs: int = 0
    k_h_w_per_hz: float = 0.0
    k_e_w_per_hz2: float = 0.0
    k_ac_per_hz2: float = 0.0
    iron_share: tuple[float, ...] = ()
    ambient_temp_c: float = 25.0

    @property
    def speed_dependent(self) -> bool:
        """True when a loss depends on speed (iron loss or AC copper factor)."""
        return self.k_h_w_per_hz > 0.0 or self.k_e_w_per_hz2 > 0.0 or self.k_ac_per_hz2 > 0.0

    def frequency_hz(self, speed_rpm: float) -> float:
        """Electrical frequency [Hz] = pole_pairs |speed_rpm| / 60."""
        return self.pole_pairs * abs(speed_rpm) / 60.0

    def iron_loss_w(self, speed_rpm: float) -> float:
        """Network iron loss [W] at ``speed_rpm``."""
        f = self.pole_pairs * abs(speed_rpm) / 60.0
        return (self.k_h_w_per_hz + self.k_e_w_per_hz2 * f) * f

    def ac_factor(self, speed_rpm: float) -> float:
        """R_ac / R_dc = 1 + k_ac f² at ``speed_rpm``."""
        f = self.pole_pairs * abs(speed_rpm) / 60.0
        return 1.0 + self.k_ac_per_hz2 * f * f


@dataclass(frozen=True)
class ThermalNetwork:
    """Nodes with heat capacities, conductances, boundaries and the copper-loss source model.

    ``loss_share[i]`` is the fraction of the network's copper resistance located in node i (sums
    to 1 over heated nodes). The network's copper loss is
    ``Q_i = loss_share_i R_ref (1 + alpha (T_i - T_ref)) I_rms^2`` with
    ``R_ref = resistance_ref_ohm`` the electrical resistance whose loss this network carries
    (Quilici et al. 2026, eq. 16-17, evaluated per node at that node's temperature).
    """

    node_names: tuple[str, ...]
    capacitance_j_k: tuple[float, ...]
    links: tuple[Link, ...]
    boundary_names: tuple[str, ...]
    boundary_links: tuple[BoundaryLink, ...]
    loss_share: tuple[float, ...]
    resistance_ref_ohm: float
    resistance_ref_temp_c: float
    alpha_per_k: float
    sensor_node: str
    #: Heat-path order of the nodes (hottest expected first); used by checks and documentation.
    heat_path: tuple[str, ...] = field(default=())
    #: Iron loss, AC copper factor and the ambient default (defaults: copper only).
    losses: ExtraLosses = field(default=ExtraLosses())

    def __post_init__(self) -> None:
        n = len(self.node_names)
        if n == 0:
            raise ConfigError("thermal network: no nodes (expected at least one)")
        if len(set(self.node_names)) != n:
            raise ConfigError("thermal network: node names must be unique")
        if len(self.capacitance_j_k) != n or len(self.loss_share) != n:
            raise ConfigError("thermal network: capacitance and loss_share need one value per node")
        if any(not (c > 0.0 and np.isfinite(c)) for c in self.capacitance_j_k):
            raise ConfigError(
                "thermal network: every capacitance must be a positive finite J/K value"
            )
        for link in self.links:
            if not (0 <= link.a < n and 0 <= link.b < n and link.a != link.b):
                raise ConfigError(f"thermal network: link {link.name!r} joins invalid nodes")
            if not (link.conductance_w_k > 0.0 and np.isfinite(link.conductance_w_k)):
                raise ConfigError(
                    f"thermal network: link {link.name!r} needs a positive conductance"
                )
        for bl in self.boundary_links:
            if not (0 <= bl.node < n and 0 <= bl.boundary < len(self.boundary_names)):
                raise ConfigError(f"thermal network: boundary link {bl.name!r} is invalid")
            if not (bl.conductance_w_k > 0.0 and np.isfinite(bl.conductance_w_k)):
                raise ConfigError(f"thermal network: boundary link {bl.name!r} needs G > 0")
        if not self.boundary_links:
            raise ConfigError(
                "thermal network: no link to a boundary (no steady state would exist)"
            )
        if self.sensor_node not in self.node_names:
            raise ConfigError(
                f"thermal network: sensor node {self.sensor_node!r} is not one of {self.node_names}"
            )
        if any(s < 0.0 for s in self.loss_share) or abs(sum(self.loss_share) - 1.0) > 1e-9:
            raise ConfigError("thermal network: loss_share must be >= 0 and sum to 1")
        lo = self.losses
        if lo.speed_dependent and lo.pole_pairs <= 0:
            raise ConfigError("thermal network: speed-dependent losses need pole_pairs >= 1")
        if any(not (v >= 0.0 and np.isfinite(v))
               for v in (lo.k_h_w_per_hz, lo.k_e_w_per_hz2, lo.k_ac_per_hz2)):
            raise ConfigError("thermal network: loss coefficients must be finite and >= 0")
        if lo.iron_share and (
            len(lo.iron_share) != n
            or any(s < 0.0 for s in lo.iron_share)
            or abs(sum(lo.iron_share) - 1.0) > 1e-9
        ):
            raise ConfigError("thermal network: iron_share needs one value >= 0 per node, sum 1")
        if (lo.k_h_w_per_hz > 0.0 or lo.k_e_w_per_hz2 > 0.0) and not lo.iron_share:
            raise ConfigError("thermal network: iron loss without iron_share")

    # --- matrices ----------------------------------------------------------------------------

    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return len(self.node_names)

    def index(self, name: str) -> int:
        """Index of the node called ``name``."""
        return self.node_names.index(name)

    def laplacian_w_k(self) -> FloatArray:
        """L [W/K]: conductance Laplacian plus boundary conductances on the diagonal."""
        n = self.n_nodes
        lap = np.zeros((n, n))
        for link in self.links:
            g = link.conductance_w_k
            lap[link.a, link.a] += g
            lap[link.b, link.b] += g
            lap[link.a, link.b] -= g
            lap[link.b, link.a] -= g
        for bl in self.boundary_links:
            lap[bl.node, bl.node] += bl.conductance_w_k
        return lap

    def boundary_matrix_w_k(self) -> FloatArray:
        """G_b [W/K], shape (n_nodes, n_boundaries): heat into node i is G_b[i, b] (T_b - T_i)."""
        gb = np.zeros((self.n_nodes, len(self.boundary_names)))
        for bl in self.boundary_links:
            gb[bl.node, bl.boundary] += bl.conductance_w_k
        return gb

    def copper_coefficients(self) -> tuple[FloatArray, FloatArray]:
        """(a [W/A^2], b [W/(A^2 K)]) with ``Q_i = I_rms^2 (a_i + b_i T_i)`` (T in °C)."""
        share = np.asarray(self.loss_share, dtype=float)
        r = self.resistance_ref_ohm
        b = share * r * self.alpha_per_k
        a = share * r * (1.0 - self.alpha_per_k * self.resistance_ref_temp_c)
        return a, b

    def effective_laplacian_w_k(self, i_rms_a: float) -> FloatArray:
        """L - I^2 diag(b): copper-loss temperature dependence moved into the system matrix."""
        _, b = self.copper_coefficients()
        return self.laplacian_w_k() - (i_rms_a * i_rms_a) * np.diag(b)

    def loss_resistance_k_w(self) -> float:
        """Hottest steady-state rise above the boundary per W of copper loss [K/W], α = 0.

        The loss is distributed over the heated nodes by ``loss_share`` (the network's own
        winding-to-coolant thermal resistance).
        """
        rise = np.linalg.solve(self.laplacian_w_k(), np.asarray(self.loss_share, dtype=float))
        return float(rise.max())

    def steady_state_c(
        self,
        i_rms_a: float,
        boundary_temps_c: Sequence[float],
        extra_heat_w: Sequence[float] | FloatArray | None = None,
    ) -> FloatArray:
        """Exact steady-state node temperatures [°C] at constant current and boundary temperatures.

        Solves ``(L - I^2 diag(b)) T = I^2 a + G_b T_b + Q_extra`` (``extra_heat_w``: a constant
        heat input per node [W], e.g. iron loss). ``i_rms_a`` is the copper-heating current (times
        sqrt(1 + k_ac f²) for AC copper loss). Raises ConfigError when the current is so high that
        copper-loss feedback has no finite steady state (thermal runaway).
        """
        a, _ = self.copper_coefficients()
        m = self.effective_laplacian_w_k(i_rms_a)
        if np.linalg.eigvalsh(0.5 * (m + m.T)).min() <= 0.0:
            raise ConfigError(
                f"thermal network: no finite steady state at I_rms = {i_rms_a:g} A "
                "(thermal runaway)"
            )
        rhs = i_rms_a * i_rms_a * a + self.boundary_matrix_w_k() @ np.asarray(boundary_temps_c)
        if extra_heat_w is not None:
            rhs = rhs + np.asarray(extra_heat_w, dtype=float)
        return np.asarray(np.linalg.solve(m, rhs), dtype=float)


@dataclass(frozen=True)
class Modal:
    """Eigen-decomposition of ``A = -C^-1 M``: ``A = V diag(lam) W`` with ``W = V^-1``."""

    lam_1_s: FloatArray
    v: FloatArray
    w: FloatArray


def modal_decomposition(capacitance_j_k: Sequence[float], m_w_k: FloatArray) -> Modal:
    """Decompose ``A = -C^-1 M`` (M symmetric) through the symmetric ``C^-1/2 M C^-1/2``."""
    c = np.asarray(capacitance_j_k, dtype=float)
    s = 1.0 / np.sqrt(c)
    sym = -(s[:, None] * m_w_k * s[None, :])
    lam, q = np.linalg.eigh(0.5 * (sym + sym.T))
    v = s[:, None] * q  # A = S Q diag(lam) Q^T S^-1
    w = q.T / s[None, :]
    return Modal(lam_1_s=lam, v=v, w=w)


def phi_functions(lam_1_s: FloatArray, t_s: float) -> tuple[FloatArray, FloatArray]:
    """(exp(lam t), (exp(lam t) - 1)/lam) elementwise; the latter -> t as lam -> 0."""
    x = lam_1_s * t_s
    e = np.exp(x)
    small = np.abs(x) < 1e-8
    safe = np.where(small, 1.0, lam_1_s)
    f1 = np.where(small, t_s * (1.0 + 0.5 * x), np.expm1(x) / safe)
    return e, f1


@dataclass(frozen=True)
class DiscreteNetwork:
    """Exact ZOH discretisation for step ``dt_s``: ``T' = ad T + bq Q + bb T_b``."""

    dt_s: float
    ad: FloatArray
    bq: FloatArray
    bb: FloatArray


def discretise(network: ThermalNetwork, dt_s: float) -> DiscreteNetwork:
    """Exact discretisation (matrix exponential via the symmetric eigendecomposition)."""
    if not (dt_s > 0.0 and np.isfinite(dt_s)):
        raise ConfigError(
            f"thermal network: step length must be a positive number of s, got {dt_s}"
        )
    modal = modal_decomposition(network.capacitance_j_k, network.laplacian_w_k())
    e, f1 = phi_functions(modal.lam_1_s, dt_s)
    ad = (modal.v * e[None, :]) @ modal.w
    integral = (modal.v * f1[None, :]) @ modal.w  # int_0^dt exp(A s) ds
    c_inv = 1.0 / np.asarray(network.capacitance_j_k)
    bq = integral * c_inv[None, :]
    bb = bq @ network.boundary_matrix_w_k()
    return DiscreteNetwork(dt_s=dt_s, ad=ad, bq=bq, bb=bb)
