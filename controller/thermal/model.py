"""Per-motor runtime thermal model: one exact-discretised network step per control tick.

Hot path: the discrete matrices are computed once per parameter set and step length, then baked as
float literals into a straight-line Python function (generated source, compiled once), so a step is
plain float arithmetic on a tuple: no numpy, no loops, no allocation beyond the new state tuple.

Copper loss is a zero-order hold over the step, evaluated at the temperatures at the step start:
``Q_i = I_rms^2 (a_i + b_i T_i)``. The linear part is exact for any step length; the copper-loss
feedback converges to the exact steady state whenever one exists.

Losses beyond copper (``ThermalNetwork.losses``, from the motor file's ``[losses]``/``[ambient]``,
see :mod:`controller.thermal.losses`): with the speed n held over the step, ``f = p |n| / 60``,
the copper term uses ``I^2 (1 + k_ac f^2)`` and the iron loss ``k_h f + k_e f^2`` enters through
one precomputed column ``B_q · iron_share`` (one multiply-add per node); an ambient boundary is a
second column of ``B_b``. A network without them is stepped by the original copper-only function.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from controller.errors import ConfigError
from controller.thermal.kernel import RUNS_COMPILED as KERNEL_RUNS_COMPILED
from controller.thermal.kernel import CopperKernel, CopperPair
from controller.thermal.losses import build_motor_network
from controller.thermal.lptn import DiscreteNetwork, ThermalNetwork, discretise
from controller.thermal.params import MotorThermalParameters
from controller.thermal.tooth import tooth_copies

#: Input guard of the step: I_rms^2 [A^2] and |coolant temperature| [°C] must stay below these.
_I2_LIMIT = 1e12
_T_LIMIT = 1e4
#: Input guard: |speed| [rpm] must stay below this.
_N_LIMIT = 1e6

StepFn = Callable[[tuple[float, ...], float, float], tuple[float, ...]]
#: ``step(i_rms_a, coolant_c, speed_rpm=0.0, ambient_c=None)`` bound to one model (losses).
LossyStepFn = Callable[..., None]
PairFn = Callable[
    [tuple[float, ...], float, float, tuple[float, ...], float, float],
    tuple[tuple[float, ...], tuple[float, ...]],
]


@dataclass(frozen=True)
class _Kernel:
    """Source lines computing the next state of one network from variables with a prefix."""

    network: ThermalNetwork
    discrete: DiscreteNetwork

    def lines(
        self, p: str, state: str, i2: str, tc: str, pfe: str = "", ta: str = ""
    ) -> tuple[list[str], str]:
        """(statements, tuple expression of the new state) for variables prefixed ``p``.

        ``pfe``: name of the network iron-loss [W] variable (its term is generated when the
        network has an iron share); ``ta``: the ambient temperature (when a 2nd boundary exists).
        """
        net, d = self.network, self.discrete
        n = net.n_nodes
        a, b = net.copper_coefficients()
        share = net.losses.iron_share
        bfe = [sum(float(d.bq[i, k]) * share[k] for k in range(n)) for i in range(n)] if (
            pfe and share
        ) else []
        heated = [i for i in range(n) if net.loss_share[i] > 0.0]
        t = [f"{p}t{i}" for i in range(n)]
        out = [f"    {', '.join(t)}{',' if n == 1 else ''} = {state}"]
        for h in heated:
            out.append(f"    {p}q{h} = {i2} * ({float(a[h])!r} + {float(b[h])!r} * {t[h]})")
        rows = []
        for i in range(n):
            terms = [f"{float(d.ad[i, j])!r} * {t[j]}" for j in range(n)]
            terms += [f"{float(d.bq[i, h])!r} * {p}q{h}" for h in heated]
            terms.append(f"{float(d.bb[i, 0])!r} * {tc}")
            if ta and d.bb.shape[1] > 1:
                terms.append(f"{float(d.bb[i, 1])!r} * {ta}")
            if bfe:
                terms.append(f"{bfe[i]!r} * {pfe}")
            rows.append(" + ".join(terms))
        return out, "(" + ", ".join(rows) + ("," if n == 1 else "") + ")"


def _compile(src: str, name: str) -> object:
    namespace: dict[str, object] = {}
    exec(compile(src, f"<thermal {name}>", "exec"), namespace)
    return namespace[name]


def is_copper_only(network: ThermalNetwork) -> bool:
    """True for the copper-only model of Quilici et al. (2026): one boundary (coolant), no
    speed-dependent loss."""
    return len(network.boundary_names) == 1 and not network.losses.speed_dependent


def copper_kernel(network: ThermalNetwork, discrete: DiscreteNetwork) -> CopperKernel:
    """The copper-only step as a native kernel (:mod:`controller.thermal.kernel`)."""
    n = network.n_nodes
    a, b = network.copper_coefficients()
    heated = [i for i in range(n) if network.loss_share[i] > 0.0]
    return CopperKernel(
        [[float(discrete.ad[i, j]) for j in range(n)] for i in range(n)],
        [[float(discrete.bq[i, h]) for h in heated] for i in range(n)],
        [float(discrete.bb[i, 0]) for i in range(n)],
        heated, [float(a[h]) for h in heated], [float(b[h]) for h in heated])


def compile_step(network: ThermalNetwork, discrete: DiscreteNetwork,
                 native: bool = KERNEL_RUNS_COMPILED) -> StepFn:
    """``f(temps, i_rms^2, coolant_c) -> temps'`` for one network: generated straight-line code,
    or (``native``, the default where the kernel module runs compiled) the native kernel."""
    if len(network.boundary_names) != 1:
        raise ConfigError("thermal model: the runtime step supports exactly one boundary (coolant)")
    if native:
        return copper_kernel(network, discrete).step
    lines, expr = _Kernel(network, discrete).lines("", "x", "i2", "tc")
    src = "\n".join(["def step(x, i2, tc):", *lines, f"    return {expr}", ""])
    fn = _compile(src, "step")
    return fn  # type: ignore[return-value]


def compile_lossy_step(model: MotorThermalModel) -> LossyStepFn:
    """The whole :meth:`MotorThermalModel.step` (input guards included) for a network with losses
    beyond copper, as one generated closure over ``model``: f = p |n| / 60, copper
    I^2 (1 + k_ac f^2), iron (k_h + k_e f) f through the column B_q·iron_share, ambient as the
    second boundary column (boundaries: coolant and optionally ``ambient``); the network's
    coefficients are literals."""
    network = model.network
    names = network.boundary_names
    if names[0] != "coolant" or len(names) > 2 or (len(names) == 2 and names[1] != "ambient"):
        raise ConfigError(
            f"thermal model: boundaries {names} (expected ('coolant',) or ('coolant', 'ambient'))"
        )
    lo = network.losses
    ambient = len(names) == 2
    src = [
        "def make(m):",
        "    def step(i_rms_a, coolant_temp_c, speed_rpm=0.0, ambient_temp_c=None):",
        "        i2 = i_rms_a * i_rms_a",
        f"        if not i2 < {_I2_LIMIT!r}:",
        "            i_rms_a = m.last_i_rms_a",
        "            i2 = i_rms_a * i_rms_a",
        f"        if not {-_T_LIMIT!r} < coolant_temp_c < {_T_LIMIT!r}:",
        "            coolant_temp_c = m.last_coolant_temp_c",
        f"        if not {-_N_LIMIT!r} < speed_rpm < {_N_LIMIT!r}:",
        "            speed_rpm = m.last_speed_rpm",
        "        else:",
        "            m.last_speed_rpm = speed_rpm",
    ]
    if ambient:
        src += [
            "        if ambient_temp_c is None:",
            "            ambient_temp_c = m.ambient_default_c",
            f"        elif {-_T_LIMIT!r} < ambient_temp_c < {_T_LIMIT!r}:",
            "            m.last_ambient_temp_c = ambient_temp_c",
            "        else:",
            "            ambient_temp_c = m.last_ambient_temp_c",
        ]
    src.append(f"        f = {lo.pole_pairs / 60.0!r} * abs(speed_rpm)")
    if lo.k_ac_per_hz2 > 0.0:
        src.append(f"        i2 = i2 * (1.0 + {lo.k_ac_per_hz2!r} * f * f)")
    if lo.iron_share:
        src.append(f"        pfe = ({lo.k_h_w_per_hz!r} + {lo.k_e_w_per_hz2!r} * f) * f")
    lines, expr = _Kernel(network, model.discrete).lines(
        "", "m.x", "i2", "coolant_temp_c", "pfe", "ambient_temp_c" if ambient else ""
    )
    src += ["    " + line for line in lines]
    src += [
        f"        m.x = {expr}",
        "        m.last_i_rms_a = i_rms_a",
        "        m.last_coolant_temp_c = coolant_temp_c",
        "    return step",
        "",
    ]
    make = _compile("\n".join(src), "make")
    return make(model)  # type: ignore[operator]


def compile_pair_step(a: MotorThermalModel, b: MotorThermalModel,
                      native: bool = KERNEL_RUNS_COMPILED) -> PairFn:
    """One call that steps two copper-only models (e.g. RL and RR): a generated function, or
    (``native``) the native kernels' pair."""
    if native:
        return CopperPair(copper_kernel(a.network, a.discrete),
                          copper_kernel(b.network, b.discrete)).step
    la, ea = _Kernel(a.network, a.discrete).lines("a", "xa", "ia2", "tca")
    lb, eb = _Kernel(b.network, b.discrete).lines("b", "xb", "ib2", "tcb")
    src = "\n".join(
        ["def pair(xa, ia2, tca, xb, ib2, tcb):", *la, *lb, f"    return {ea}, {eb}", ""]
    )
    fn = _compile(src, "pair")
    return fn  # type: ignore[return-value]


class MotorThermalModel:
    """One motor's thermal network, stepped every tick on measured I_rms and coolant temperature.

    ``network_or_params``: a :class:`ThermalNetwork` or :class:`MotorThermalParameters` (the tooth
    network is then derived from it). ``dt_s``: the fixed step [s]. ``initial_temp_c``: all nodes
    start at this temperature [°C].
    """

    def __init__(
        self,
        network_or_params: ThermalNetwork | MotorThermalParameters,
        dt_s: float,
        initial_temp_c: float,
    ) -> None:
        if isinstance(network_or_params, MotorThermalParameters):
            self.params: MotorThermalParameters | None = network_or_params
            self.network = build_motor_network(network_or_params)
            self.copies = tooth_copies(network_or_params)
        else:
            self.params = None
            self.network = network_or_params
            self.copies = 1.0
        self.dt_s = float(dt_s)
        self.discrete = discretise(self.network, self.dt_s)
        lo = self.network.losses
        #: True: the copper-only network (speed and ambient are ignored by ``step``).
        self.copper_only = is_copper_only(self.network)
        if self.copper_only:
            self._step = compile_step(self.network, self.discrete)
        self._pp_per_60 = lo.pole_pairs / 60.0
        self._kac = lo.k_ac_per_hz2
        self.ambient_default_c = float(lo.ambient_temp_c)
        self._sensor = self.network.index(self.network.sensor_node)
        self._winding = tuple(i for i, s in enumerate(self.network.loss_share) if s > 0.0)
        self._winding_get = operator.itemgetter(*self._winding)
        self._a, self._b = (
            tuple(float(v) for v in arr) for arr in self.network.copper_coefficients()
        )
        if not -_T_LIMIT < initial_temp_c < _T_LIMIT:
            raise ConfigError(
                f"thermal model: initial temperature {initial_temp_c} °C is not a finite value"
            )
        self.x: tuple[float, ...] = (float(initial_temp_c),) * self.network.n_nodes
        self.last_i_rms_a = 0.0
        self.last_coolant_temp_c = float(initial_temp_c)
        #: Last valid speed [rpm] and ambient temperature [°C] (only tracked when not copper-only).
        self.last_speed_rpm = 0.0
        self.last_ambient_temp_c = self.ambient_default_c
        # hot path: the variant bound on the instance (no per-tick dispatch)
        if self.copper_only:
            self.step = self._step_copper  # type: ignore[method-assign]
        else:
            self._step_lossy = compile_lossy_step(self)
            self.step = self._step_lossy  # type: ignore[method-assign]

    # --- hot path ----------------------------------------------------------------------------

    def step(
        self,
        i_rms_a: float,
        coolant_temp_c: float,
        speed_rpm: float = 0.0,
        ambient_temp_c: float | None = None,
    ) -> None:
        """Advance one step with ``i_rms_a`` [A], ``coolant_temp_c`` [°C] and ``speed_rpm``
        (mechanical) [rpm] held over it; ``ambient_temp_c`` [°C], None = the motor file's
        ``[ambient] temp_c``. Speed and ambient only matter when the file has losses beyond copper.

        Guard: a NaN, infinite or absurd input (|I| >= 1e6 A, |T| >= 1e4 °C, |n| >= 1e6 rpm) never
        reaches the state; the last valid value of that input is held instead.
        (The constructor binds ``self.step`` directly to the copper-only or the lossy variant, so
        a tick pays no dispatch.)
        """
        if self.copper_only:
            self._step_copper(i_rms_a, coolant_temp_c, speed_rpm, ambient_temp_c)
        else:
            self._step_lossy(i_rms_a, coolant_temp_c, speed_rpm, ambient_temp_c)

    def _step_copper(
        self,
        i_rms_a: float,
        coolant_temp_c: float,
        speed_rpm: float = 0.0,
        ambient_temp_c: float | None = None,
    ) -> None:
        """:meth:`step` of a copper-only network (speed and ambient unused)."""
        i2 = i_rms_a * i_rms_a
        if not i2 < _I2_LIMIT:  # also False for NaN
            i_rms_a = self.last_i_rms_a
            i2 = i_rms_a * i_rms_a
        if not -_T_LIMIT < coolant_temp_c < _T_LIMIT:
            coolant_temp_c = self.last_coolant_temp_c
        self.x = self._step(self.x, i2, coolant_temp_c)
        self.last_i_rms_a = i_rms_a
        self.last_coolant_temp_c = coolant_temp_c

    # --- outputs -----------------------------------------------------------------------------

    @property
    def node_names(self) -> tuple[str, ...]:
        """Node names in the network's (heat-path) order."""
        return self.network.node_names

    @property
    def temps_c(self) -> tuple[float, ...]:
        """Node temperatures [°C], in ``node_names`` order."""
        return self.x

    def temps_by_name(self) -> dict[str, float]:
        """Node temperatures [°C] by node name."""
        return dict(zip(self.network.node_names, self.x, strict=True))

    @property
    def hottest_temp_c(self) -> float:
        """Temperature of the hottest node [°C]."""
        return max(self.x)

    @property
    def sensor_temp_c(self) -> float:
        """Temperature of the node at the motor's temperature-sensor location [°C]."""
        return self.x[self._sensor]

    @property
    def winding_temp_c(self) -> float:
        """Hottest winding section [°C] (the insulation limit applies to it)."""
        if len(self._winding) == 1:
            return self.x[self._winding[0]]
        return max(self._winding_get(self.x))

    @property
    def winding_mean_temp_c(self) -> float:
        """Loss-weighted mean winding temperature [°C]."""
        share = self.network.loss_share
        return sum(share[i] * self.x[i] for i in self._winding)

    def copper_loss_w(self, i_rms_a: float, speed_rpm: float = 0.0) -> float:
        """Whole-motor copper loss [W] at the present temperatures:
        copies × Σ I² (1 + k_ac f²) (a + b T)."""
        f = self._pp_per_60 * abs(speed_rpm)
        i2 = i_rms_a * i_rms_a * (1.0 + self._kac * f * f)
        return self.copies * sum(i2 * (self._a[i] + self._b[i] * self.x[i]) for i in self._winding)

    def iron_loss_w(self, speed_rpm: float) -> float:
        """Whole-motor iron loss [W] = copies × (k_h f + k_e f²) of the network."""
        return self.copies * self.network.losses.iron_loss_w(speed_rpm)

    def model_health_c(self, measured_motor_temp_c: float) -> float:
        """Measured motor temperature minus the model's sensor node [°C] (never fed back)."""
        return measured_motor_temp_c - self.x[self._sensor]

    def set_temps(self, temps_c: Sequence[float]) -> None:
        """Replace the state (one temperature per node, °C; all finite)."""
        if len(temps_c) != self.network.n_nodes:
            raise ConfigError(
                f"thermal model: {len(temps_c)} temperatures given, {self.network.n_nodes} nodes"
            )
        if not all(-_T_LIMIT < t < _T_LIMIT for t in temps_c):
            raise ConfigError("thermal model: node temperatures must be finite °C values")
        self.x = tuple(float(t) for t in temps_c)

    def reset(self, temp_c: float) -> None:
        """Put every node at ``temp_c`` [°C]; a non-finite value is ignored (state kept)."""
        if -_T_LIMIT < temp_c < _T_LIMIT:
            self.x = (float(temp_c),) * self.network.n_nodes
            self.last_coolant_temp_c = float(temp_c)


class MotorThermalPair:
    """The lean path for two motors: one generated call steps both models per tick."""

    def __init__(self, a: MotorThermalModel, b: MotorThermalModel) -> None:
        if a.dt_s != b.dt_s:
            raise ConfigError("thermal pair: both models need the same step length")
        self.a, self.b = a, b
        #: The fused call covers copper-only networks; others step each model (speed, ambient).
        self.fused = a.copper_only and b.copper_only
        if self.fused:
            self._pair = compile_pair_step(a, b)

    def step(
        self,
        i_rms_a_a: float,
        coolant_a_c: float,
        i_rms_b_a: float,
        coolant_b_c: float,
        speed_a_rpm: float = 0.0,
        speed_b_rpm: float = 0.0,
    ) -> None:
        """Advance both motors one step (currents in A RMS, coolant temperatures in °C,
        mechanical speeds in rpm — used when the models have speed-dependent losses)."""
        a, b = self.a, self.b
        if not self.fused:
            a.step(i_rms_a_a, coolant_a_c, speed_a_rpm)
            b.step(i_rms_b_a, coolant_b_c, speed_b_rpm)
            return
        ia2 = i_rms_a_a * i_rms_a_a
        ib2 = i_rms_b_a * i_rms_b_a
        if not (
            ia2 < _I2_LIMIT
            and ib2 < _I2_LIMIT
            and -_T_LIMIT < coolant_a_c < _T_LIMIT
            and -_T_LIMIT < coolant_b_c < _T_LIMIT
        ):  # rare path: per-input guard of MotorThermalModel.step
            a.step(i_rms_a_a, coolant_a_c)
            b.step(i_rms_b_a, coolant_b_c)
            return
        a.x, b.x = self._pair(a.x, ia2, coolant_a_c, b.x, ib2, coolant_b_c)
        a.last_i_rms_a, a.last_coolant_temp_c = i_rms_a_a, coolant_a_c
        b.last_i_rms_a, b.last_coolant_temp_c = i_rms_b_a, coolant_b_c
