"""The EMRAX 188 HV stator-tooth network, DERIVED from geometry and materials (Quilici et al. 2026,
eq. 9-14).

Geometry (one tooth of ``n_teeth``, pitch angle θ = 2π/n_teeth): the coil sides (thickness t_w)
run radially from the internal to the external radius along both flanks of the iron tooth,
separated from it by the nylon insulation (t_i); adjacent coils are ``tooth_gap`` apart, so the
iron width at radius r is ``w(r) = θ r - c`` with ``c = gap + 2 (t_w + t_i)``. The tooth and the
coil ends sit on the aluminium hub (r < r_int, axial size L_hub) that carries the cooling pipe: a
ring of diameter d running around the stator, its wall ``s`` radially inside the coil (r_int), so
its centre is at ``r_int - s - d/2`` and each tooth has ``θ (r_int - s - d/2)`` of it.

The coil, insulation and tooth are cut into ``N`` radial sections (section 1 = outer, farthest
from the coolant). Nodes: winding_k, insulation_k, iron_k (k = 1..N) and hub; boundary: coolant.
Heat paths: winding_k → insulation_k → iron_k (across the layers), winding_k → winding_k+1 (along
the coil), iron_k → iron_k+1 (along the tapered tooth), inner iron section → hub (tooth root),
inner winding section → hub (coil end), hub → coolant (aluminium, convection 1/(hA), eq. 14).

Layered winding/insulation (``layer_conduction``): ``"k_eq"`` (default, Quilici et al. (2026) as
written) uses eq. 13's equivalent conductivity k_eq = Σ k_n L_n / Σ L_n for every conduction path
through the winding and its insulation; ``"series"`` uses k_eq along the layers only and puts the
nylon in series across them (eq. 12 per layer; physically the correct combination for heat flowing
through the layers, and about 1.3 K/W more per half tooth). The stator–hub contact resistance is
``contact_total_m2k_w`` (0 in the a priori model of Quilici et al. (2026); calibration can add one).

Every conductance and capacitance is computed for the full tooth and then multiplied by the symmetry
fraction (½ for the half tooth of Quilici et al. (2026), Fig. 6a): temperatures are the same, all C,
G and the copper resistance carried are halved.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.errors import ConfigError
from controller.thermal.lptn import BoundaryLink, Link, ThermalNetwork
from controller.thermal.params import MotorThermalParameters


@dataclass(frozen=True)
class Derived:
    """One derived quantity: symbol, formula, the numbers put in, value and unit."""

    kind: str  # "C", "R", "Q" or "geom"
    name: str
    formula: str
    numbers: str
    value: float
    unit: str


@dataclass(frozen=True)
class ToothDerivation:
    """The network and the table of how each of its values was derived."""

    network: ThermalNetwork
    rows: tuple[Derived, ...]
    symmetry_fraction: float


def section_names(n_sections: int) -> list[str]:
    """Radial section labels, outer (farthest from the coolant) first."""
    if n_sections == 2:
        return ["outer", "inner"]
    if n_sections == 3:
        return ["outer", "middle", "inner"]
    return [str(k + 1) for k in range(n_sections)]


def symmetry_fraction(params: MotorThermalParameters) -> float:
    """The fraction of one tooth the network models (½ for ``symmetry = "half_tooth"``)."""
    return 0.5 if params.symmetry == "half_tooth" else 1.0


def _mm(x: float) -> str:
    return f"{x * 1e3:.4g} mm"


@dataclass(frozen=True)
class _Tooth:
    """The geometry of one tooth and its coil sides, in the symbols of the module docstring."""

    n_sections: int
    theta: float  # pitch angle [rad]
    t_w: float  # winding (coil side) thickness [m]
    t_i: float  # insulation thickness [m]
    r_o: float  # external radius [m]
    r_i: float  # internal radius [m]
    l_ax: float  # tooth axial length [m]
    l_hub: float  # hub axial length [m]
    c_w: float  # what the coils and gap take from the pitch: gap + 2 (t_w + t_i) [m]
    f_sym: float  # symmetry fraction of the tooth modelled
    k_eq: float  # eq. 13 equivalent conductivity of winding and insulation [W/(m K)]
    k_ins: float  # insulation conductivity [W/(m K)]
    series: bool  # nylon in series across the layers (``layer_conduction = "series"``)

    @property
    def dr(self) -> float:
        """Radial size of one section [m]."""
        return (self.r_o - self.r_i) / self.n_sections

    @property
    def l_contact(self) -> float:
        """Axial length over which the stator touches the hub [m]."""
        return min(self.l_ax, self.l_hub)

    @property
    def a_flanks(self) -> float:
        """Both flanks of one section [m²]."""
        return 2.0 * self.dr * self.l_ax

    @property
    def a_coil(self) -> float:
        """Coil-side cross-section (both sides), normal to r [m²]."""
        return 2.0 * (self.t_w + self.t_i) * self.l_ax

    @property
    def k_across(self) -> float:
        """Conductivity of the insulation across the layers [W/(m K)]."""
        return self.k_ins if self.series else self.k_eq

    def width(self, r: float) -> float:
        """Iron width at radius ``r`` [m]."""
        return self.theta * r - self.c_w

    def centre(self, k: int) -> float:
        """Radius of the centre of section ``k`` (0 = outer) [m]."""
        return self.r_o - (k + 0.5) * self.dr


def _tooth_geometry(params: MotorThermalParameters) -> _Tooth:
    """The tooth's geometry from the parameter file; refuses one that leaves no iron."""
    g = params.geometry
    cu, ins = params.copper, params.insulation
    tw, ti = g.winding_thickness_m, g.insulation_thickness_m
    theta = 2.0 * math.pi / params.n_teeth
    c_w = g.tooth_gap_m + 2.0 * (tw + ti)
    w_root = theta * g.inner_radius_m - c_w
    if w_root <= 0.0:
        raise ConfigError(
            f"{params.source_path}: geometry leaves no iron at the internal radius "
            f"(θ r_int - gap - 2(t_w + t_i) = {w_root * 1e3:.3g} mm)"
        )
    return _Tooth(
        n_sections=params.winding_sections,
        theta=theta,
        t_w=tw,
        t_i=ti,
        r_o=g.outer_radius_m,
        r_i=g.inner_radius_m,
        l_ax=g.tooth_axial_length_m,
        l_hub=g.hub_axial_length_m,
        c_w=c_w,
        f_sym=symmetry_fraction(params),
        k_eq=(cu.k_w_mk * tw + ins.k_w_mk * ti) / (tw + ti),
        k_ins=ins.k_w_mk,
        series=params.layer_conduction == "series",
    )


def _geometry_rows(params: MotorThermalParameters, tooth: _Tooth) -> list[Derived]:
    """The derivation table's geometry rows: θ, the iron width, k_eq and f_sym."""
    cu, ins = params.copper, params.insulation
    tw, ti, r_i, r_o = tooth.t_w, tooth.t_i, tooth.r_i, tooth.r_o
    return [
        Derived("geom", "θ", "2π / n_teeth", f"2π / {params.n_teeth}", tooth.theta, "rad"),
        Derived(
            "geom",
            "w_fe(r_mid)",
            "θ r - gap - 2 (t_w + t_i)",
            f"{_mm(tooth.width(r_i))} at r_int … {_mm(tooth.width(r_o))} at r_ext",
            tooth.width(0.5 * (r_i + r_o)),
            "m",
        ),
        Derived(
            "geom",
            "k_eq",
            "(k_cu t_w + k_ins t_i) / (t_w + t_i)   [eq. 13]",
            f"({cu.k_w_mk:g}·{_mm(tw)} + {ins.k_w_mk:g}·{_mm(ti)}) / {_mm(tw + ti)}",
            tooth.k_eq,
            "W/(m K)",
        ),
        Derived(
            "geom",
            "f_sym",
            "symmetry fraction of the tooth modelled",
            params.symmetry,
            tooth.f_sym,
            "-",
        ),
    ]


class _NetworkBuilder:
    """Collects the nodes' capacitances, the links and the derivation rows, in order."""

    def __init__(self, names: list[str], f_sym: float, capacitance_scale: float) -> None:
        self.names = names
        self.idx = {name: i for i, name in enumerate(names)}
        self.f_sym = f_sym
        self.c_scale = capacitance_scale
        self.cap: dict[str, float] = {}
        self.links: list[Link] = []
        self.rows: list[Derived] = []

    def add_c(
        self, node: str, volume_m3: float, mat_name: str, rho: float, cp: float, vol_text: str
    ) -> None:
        """Capacitance of ``node`` [J/K] from its volume [m³] and material (eq. 9-10)."""
        f_sym, c_scale = self.f_sym, self.c_scale
        value = f_sym * c_scale * rho * volume_m3 * cp
        self.cap[node] = value
        self.rows.append(
            Derived(
                "C",
                f"C[{node}]",
                f"f_sym·s_C·ρ_{mat_name}·V·cp_{mat_name}   [eq. 9-10]",
                f"{f_sym:g}·{c_scale:g}·{rho:g}·{volume_m3 * 1e6:.4g} cm³ ({vol_text})·{cp:g}",
                value,
                "J/K",
            )
        )

    def add_r(self, a: str, b: str, r_full: float, formula: str, numbers: str) -> None:
        """Link ``a``–``b`` of the full tooth's resistance ``r_full`` [K/W]."""
        r = r_full / self.f_sym
        self.links.append(Link(self.idx[a], self.idx[b], 1.0 / r, f"{a}-{b}"))
        self.rows.append(Derived("R", f"R[{a}–{b}]", f"({formula}) / f_sym", numbers, r, "K/W"))


def _add_sections(
    net: _NetworkBuilder,
    params: MotorThermalParameters,
    tooth: _Tooth,
    winding: list[str],
    insulation: list[str],
    iron: list[str],
) -> None:
    """Each radial section's capacitances, its paths across the layers and along the coil and
    the tooth to the next section (eq. 9-13)."""
    cu, ins, fe = params.copper, params.insulation, params.iron
    n, dr, lax, tw, ti = tooth.n_sections, tooth.dr, tooth.l_ax, tooth.t_w, tooth.t_i
    a_flanks, a_coil, k_eq = tooth.a_flanks, tooth.a_coil, tooth.k_eq
    k_name = "k_ins" if tooth.series else "k_eq"
    for k in range(n):
        r_lo, r_hi = tooth.r_o - (k + 1) * dr, tooth.r_o - k * dr
        v_cu = 2.0 * tw * lax * dr
        net.add_c(
            winding[k], v_cu, "cu", cu.density_kg_m3, cu.cp_j_kgk, f"2·t_w·L_ax·Δr, Δr={_mm(dr)}"
        )
        v_ins = 2.0 * ti * lax * dr
        net.add_c(insulation[k], v_ins, "ins", ins.density_kg_m3, ins.cp_j_kgk, "2·t_i·L_ax·Δr")
        v_fe = lax * (0.5 * tooth.theta * (r_hi**2 - r_lo**2) - tooth.c_w * dr)
        net.add_c(
            iron[k], v_fe, "fe", fe.density_kg_m3, fe.cp_j_kgk, "L_ax·∫w_fe dr over the section"
        )
        if tooth.series:
            r_wi = (0.5 * tw) / (cu.k_w_mk * a_flanks) + (0.5 * ti) / (ins.k_w_mk * a_flanks)
            f_wi = "(t_w/2)/(k_cu A) + (t_i/2)/(k_ins A), A = 2 Δr L_ax   [eq. 12, series]"
        else:
            r_wi = (0.5 * (tw + ti)) / (k_eq * a_flanks)
            f_wi = "((t_w + t_i)/2)/(k_eq A), A = 2 Δr L_ax   [eq. 12-13]"
        net.add_r(winding[k], insulation[k], r_wi, f_wi, f"A = {a_flanks * 1e6:.4g} mm²")
        w_c = tooth.width(tooth.centre(k))
        r_if = (0.5 * ti) / (tooth.k_across * a_flanks) + (0.5 * w_c) / (fe.k_w_mk * a_flanks)
        eq = "12" if tooth.series else "12-13"
        net.add_r(
            insulation[k],
            iron[k],
            r_if,
            f"(t_i/2)/({k_name} A) + (w_fe(r_k)/2)/(k_fe A)   [eq. {eq}]",
            f"A = {a_flanks * 1e6:.4g} mm², w_fe = {_mm(w_c)}",
        )
        if k + 1 < n:
            net.add_r(
                winding[k],
                winding[k + 1],
                dr / (k_eq * a_coil),
                "Δr / (k_eq A_coil), A_coil = 2 (t_w + t_i) L_ax   [eq. 12-13]",
                f"Δr = {_mm(dr)}, A_coil = {a_coil * 1e6:.4g} mm²",
            )
            w_next = tooth.width(tooth.centre(k + 1))
            net.add_r(
                iron[k],
                iron[k + 1],
                math.log(w_c / w_next) / (tooth.theta * fe.k_w_mk * lax),
                "ln(w_fe(r_k)/w_fe(r_k+1)) / (θ k_fe L_ax)   [eq. 11, tapered tooth]",
                f"w = {_mm(w_c)} → {_mm(w_next)}",
            )


def _add_hub(
    net: _NetworkBuilder,
    params: MotorThermalParameters,
    tooth: _Tooth,
    inner_winding: str,
    inner_iron: str,
) -> float:
    """The hub node, the tooth root and the coil end into it, and the hub's row to the coolant
    (eq. 11, 14). Returns the hub–coolant resistance [K/W] of the modelled fraction."""
    g, al, fe = params.geometry, params.aluminium, params.iron
    theta, r_i, lax, lhub = tooth.theta, tooth.r_i, tooth.l_ax, tooth.l_hub
    tw, ti, dr, lcontact = tooth.t_w, tooth.t_i, tooth.dr, tooth.l_contact
    k_name = "k_ins" if tooth.series else "k_eq"
    r_contact = params.contact_total_m2k_w
    # Hub: aluminium sector below r_int, its node at r_m = sqrt(r_int (r_int - s)).
    r_top = r_i - g.pipe_to_winding_distance_m  # top of the pipe
    r_m = math.sqrt(r_i * r_top)
    r_pipe = r_top - 0.5 * g.cooling_pipe_diameter_m
    v_hub = theta * 0.5 * (r_i**2 - g.hub_inner_radius_m**2) * lhub - (
        0.25 * math.pi * g.cooling_pipe_diameter_m**2 * theta * r_pipe
    )
    net.add_c(
        "hub",
        v_hub,
        "al",
        al.density_kg_m3,
        al.cp_j_kgk,
        "θ/2 (r_int² - r_hub²) L_hub - π d²/4 · θ r_pipe",
    )
    w_root = tooth.width(r_i)
    a_root = w_root * lcontact
    r_root = (
        math.log(tooth.width(tooth.centre(tooth.n_sections - 1)) / w_root)
        / (theta * fe.k_w_mk * lax)
        + r_contact / a_root
        + math.log(r_i / r_m) / ((w_root / r_i) * al.k_w_mk * lhub)
    )
    net.add_r(
        inner_iron,
        "hub",
        r_root,
        "ln(w_fe(r_N)/w_fe(r_int))/(θ k_fe L_ax) + R''_c/A_root"
        " + ln(r_int/r_m)/(φ_root k_al L_hub)",
        f"A_root = {_mm(w_root)}·{_mm(lcontact)}, φ_root = w_root/r_int, "
        f"R''_c = {r_contact:.3g} m²K/W",
    )
    a_face = 2.0 * (tw + ti) * lcontact
    r_end = (
        (0.5 * dr) / (tooth.k_eq * tooth.a_coil)
        + ti / (tooth.k_across * a_face)
        + r_contact / a_face
        + math.log(r_i / r_m) / ((2.0 * (tw + ti) / r_i) * al.k_w_mk * lhub)
    )
    net.add_r(
        inner_winding,
        "hub",
        r_end,
        f"(Δr/2)/(k_eq A_coil) + t_i/({k_name} A_face) + R''_c/A_face"
        " + ln(r_int/r_m)/(φ_coil k_al L_hub)",
        f"A_face = 2 (t_w + t_i)·{_mm(lcontact)} = {a_face * 1e6:.4g} mm²",
    )
    h = params.coolant_h_w_m2k * params.calibration.convection_scale
    a_pipe = math.pi * g.cooling_pipe_diameter_m * theta * r_pipe
    r_cond_hub = math.log(r_m / r_top) / (theta * al.k_w_mk * lhub)
    r_conv = 1.0 / (h * a_pipe)
    r_cool = (r_cond_hub + r_conv) / tooth.f_sym
    net.rows.append(
        Derived(
            "R",
            "R[hub–coolant]",
            "(ln(r_m/r_pipe_top)/(θ k_al L_hub) + 1/(h A_pipe)) / f_sym   [eq. 11, 14]",
            f"A_pipe = π d θ r_pipe = {a_pipe * 1e6:.4g} mm², h = {h:g} W/m²K, "
            f"conduction {r_cond_hub:.4g} + convection {r_conv:.4g} K/W (full tooth)",
            r_cool,
            "K/W",
        )
    )
    return r_cool


def _copper_row(params: MotorThermalParameters, f_sym: float) -> Derived:
    """The copper resistance [Ω] the network carries (its losses are R_cu(T) I_rms²)."""
    return Derived(
        "Q",
        "R_cu,network",
        "f_sym · n_phases · R_phase / n_teeth  (Q = R_cu(T) I_rms², eq. 16-17)",
        f"{f_sym:g}·{params.n_phases}·{params.phase_resistance_ohm * 1e3:g} mΩ"
        f" / {params.n_teeth}",
        params.n_phases * params.phase_resistance_ohm / params.n_teeth * f_sym,
        "Ω",
    )


def derive_tooth_network(params: MotorThermalParameters) -> ToothDerivation:
    """Derive every R and C of the tooth network from the parameter file (see module docstring):
    the geometry, the radial sections, the hub and its coolant path, the copper and the other
    losses."""
    tooth = _tooth_geometry(params)
    labels = section_names(tooth.n_sections)
    winding = [f"winding_{s}" for s in labels]
    insulation = [f"insulation_{s}" for s in labels]
    iron = [f"iron_{s}" for s in labels]
    names = [*winding, *insulation, *iron, "hub"]
    net = _NetworkBuilder(names, tooth.f_sym, params.calibration.capacitance_scale)
    net.rows.extend(_geometry_rows(params, tooth))
    _add_sections(net, params, tooth, winding, insulation, iron)
    r_cool = _add_hub(net, params, tooth, winding[-1], iron[-1])
    copper = _copper_row(params, tooth.f_sym)
    net.rows.append(copper)
    net.rows.extend(_loss_rows(params, iron, [net.cap[name] for name in iron], tooth.f_sym))
    share = [1.0 / tooth.n_sections if name in winding else 0.0 for name in names]
    network = ThermalNetwork(
        node_names=tuple(names),
        capacitance_j_k=tuple(net.cap[name] for name in names),
        links=tuple(net.links),
        boundary_names=("coolant",),
        boundary_links=(BoundaryLink(net.idx["hub"], 0, 1.0 / r_cool, "hub-coolant"),),
        loss_share=tuple(share),
        resistance_ref_ohm=copper.value,
        resistance_ref_temp_c=params.resistance_ref_temp_c,
        alpha_per_k=params.alpha_per_k,
        sensor_node=params.sensor_node,
        heat_path=tuple(names),
    )
    return ToothDerivation(network=network, rows=tuple(net.rows), symmetry_fraction=tooth.f_sym)


def _loss_rows(
    params: MotorThermalParameters, iron: list[str], iron_c: list[float], f_sym: float
) -> list[Derived]:
    """Describe rows for the losses beyond copper (``[losses]``, ``[ambient]``; 0 = none)."""
    lp = params.losses
    copies = params.n_teeth / f_sym
    pp = lp.pole_pairs
    total_c = sum(iron_c)
    split = ", ".join(f"{name} {c / total_c:.3f}" for name, c in zip(iron, iron_c, strict=True))
    return [
        Derived(
            "Q",
            "k_h (iron, hysteresis)",
            "P_fe = k_h f + k_e f² (whole motor), f = p |n| / 60; network carries P_fe / copies "
            "over the iron nodes by heat capacity",
            f"p = {pp}, copies = {copies:g}, split {split}",
            lp.k_h_w_per_hz,
            "W/Hz",
        ),
        Derived(
            "Q",
            "k_e (iron, eddy)",
            "see k_h",
            f"at 6000 rpm: f = {pp * 100:g} Hz, P_fe = "
            f"{(lp.k_h_w_per_hz + lp.k_e_w_per_hz2 * pp * 100.0) * pp * 100.0:.4g} W (motor)",
            lp.k_e_w_per_hz2,
            "W/Hz²",
        ),
        Derived(
            "Q",
            "k_ac (AC copper)",
            "copper loss × (1 + k_ac f²) in every winding node",
            f"at 6000 rpm: × {1.0 + lp.k_ac_per_hz2 * (pp * 100.0) ** 2:.4g}",
            lp.k_ac_per_hz2,
            "1/Hz²",
        ),
        Derived(
            "R",
            "G_amb (ambient exchange)",
            "G_amb (whole motor) from the node to boundary 'ambient'; network carries G_amb / "
            "copies",
            f"node {lp.ambient_node}, T_amb default {lp.ambient_temp_c:g} °C"
            + ("" if lp.ambient_conductance_w_k > 0.0 else " (0: no ambient boundary)"),
            lp.ambient_conductance_w_k,
            "W/K",
        ),
    ]


def build_tooth_network(params: MotorThermalParameters) -> ThermalNetwork:
    """The tooth network derived from ``params`` (see :func:`derive_tooth_network`)."""
    return derive_tooth_network(params).network


def tooth_copies(params: MotorThermalParameters) -> float:
    """How many copies of the modelled network make the whole motor (n_teeth / f_sym)."""
    return params.n_teeth / symmetry_fraction(params)
