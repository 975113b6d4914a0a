"""Heat sources and paths beyond the copper loss of Quilici et al. (2026): what ``powerctl
diagnose`` fits.

Whole-motor parameters from the motor file's ``[losses]`` and ``[ambient]`` tables (all default 0:
the copper-only model of Quilici et al. (2026)):

* iron loss (hysteresis + eddy): ``P_fe = k_h f + k_e f²`` [W], ``f = pole_pairs |n| / 60`` [Hz]
  the electrical frequency from the mechanical speed n [rpm]; the network carries ``P_fe / copies``,
  split over the iron nodes in proportion to their heat capacity (iron volume: uniform loss density,
  as ``powerctl diagnose thermal`` uses it: its candidate structures are built by this module).
* AC copper loss (frequency-dependent resistance, PWM ripple): every winding node's copper loss
  ``I² R(T)`` times ``1 + k_ac f²``.
* ambient exchange: a conductance ``G_amb / copies`` [W/K] from one node (default ``winding_outer``,
  the node the diagnosis fits it on) to a second boundary ``ambient``.

:func:`build_motor_network` returns the tooth network with these attached; the runtime model and
the predictor read them from ``ThermalNetwork.losses`` (network-level values).
"""

from __future__ import annotations

from dataclasses import replace

from controller.errors import ConfigError
from controller.thermal.lptn import BoundaryLink, ExtraLosses, ThermalNetwork
from controller.thermal.params import MotorThermalParameters
from controller.thermal.tooth import build_tooth_network, tooth_copies


def iron_share(network: ThermalNetwork) -> tuple[float, ...]:
    """Fraction of the iron loss per node: the ``iron_*`` nodes by heat capacity (sums to 1)."""
    cap = [c if n.startswith("iron") else 0.0
           for n, c in zip(network.node_names, network.capacitance_j_k, strict=True)]
    total = sum(cap)
    if total <= 0.0:
        raise ConfigError("thermal network: no iron node to carry the iron loss")
    return tuple(c / total for c in cap)


def with_losses(network: ThermalNetwork, params: MotorThermalParameters) -> ThermalNetwork:
    """``network`` (one of ``tooth_copies(params)`` copies) with the file's losses and ambient."""
    lp = params.losses
    copies = tooth_copies(params)
    speed = lp.k_h_w_per_hz > 0.0 or lp.k_e_w_per_hz2 > 0.0 or lp.k_ac_per_hz2 > 0.0
    out = network
    if speed:
        out = replace(
            out,
            losses=ExtraLosses(
                pole_pairs=lp.pole_pairs,
                k_h_w_per_hz=lp.k_h_w_per_hz / copies,
                k_e_w_per_hz2=lp.k_e_w_per_hz2 / copies,
                k_ac_per_hz2=lp.k_ac_per_hz2,
                iron_share=iron_share(network) if lp.k_h_w_per_hz + lp.k_e_w_per_hz2 > 0.0
                else (),
                ambient_temp_c=lp.ambient_temp_c,
            ),
        )
    if lp.ambient_conductance_w_k > 0.0:
        if lp.ambient_node not in network.node_names:
            raise ConfigError(
                f"{params.source_path}: ambient.node = {lp.ambient_node!r} is not one of "
                f"{network.node_names}"
            )
        b = len(out.boundary_names)
        out = replace(
            out,
            boundary_names=(*out.boundary_names, "ambient"),
            boundary_links=(
                *out.boundary_links,
                BoundaryLink(network.index(lp.ambient_node), b,
                             lp.ambient_conductance_w_k / copies, "ambient_exchange"),
            ),
            losses=replace(out.losses, ambient_temp_c=lp.ambient_temp_c),
        )
    return out


def build_motor_network(params: MotorThermalParameters) -> ThermalNetwork:
    """The tooth network derived from ``params`` with its losses beyond copper and ambient path."""
    return with_losses(build_tooth_network(params), params)
