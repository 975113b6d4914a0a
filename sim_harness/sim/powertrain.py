"""Two motors + inverters that obey the controller's published limits, and the limit decoder.

The plant reads the frames the controller sent (as the VCU and the inverters on the car do):
``PowerLimits`` (pack current and power), ``MotorLimits`` (RMS current per motor) and, per
inverter, the DTI ``SetMaxDc/SetMaxDcBrake/SetMaxAc/SetMaxAcBrake`` commands. Per tick and motor:

1. torque request clipped to the motor envelope: |T| ≤ min(T_max, P_max/ω), 0 above max speed;
2. |T| ≤ K_t · min(MotorLimits RMS, SetMaxAc[Brake] peak × peak-to-RMS);
3. DC power P(T) = (T ω + P_cu + P_fe)/η (motoring) or × η (regenerating), with
   P_cu = 3 R(T_w) (T/K_t)² and P_fe = k_fe (rpm/1000)²; P ≤ P_dis/n and P ≥ −P_chg/n (the VCU
   splits the pack power limit equally between the n inverters);
4. DC current I = P/V with V = E − R·ΣI solved for the pack; I ≤ min(SetMaxDc, DCL/n) and
   −I ≤ min(SetMaxDcBrake, CCL/n); a clipped inverter's torque is recomputed from its power.

So the battery current never exceeds the published limits (except by float rounding).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache
from typing import Protocol

import can
from cantools.database.can import Database

from controller.can_codec import DecodeFn, compile_decoder
from controller.config.settings import Settings
from controller.limits.reasons import Reason
from controller.runtime.dbc import find_message
from controller.runtime.signal_map import EXTENDED_FLAG
from sim_harness.sim.config import PowertrainSim


class DcSource(Protocol):
    """What the DC link needs of the pack (:class:`sim_harness.sim.battery.TruthPack`)."""

    def emf_and_resistance(self) -> tuple[float, float]:
        """(E [V], R [Ω]) seen by the DC link now: V = E − R·I."""
        ...


#: Cause codes of a torque cut that are not a controller reason (negative: never on the bus).
CUT_NONE = -1
#: Added to the reason code when a charge-side (regeneration) limit cut the torque.
CUT_REGEN = 1000


@cache
def cut_name(code: int) -> str:
    """Readable name of a cut code: the reason, ``REGEN_<reason>`` on the charge side (cached:
    the closed loop names the binding cut every tick)."""
    if code >= CUT_REGEN:
        return "REGEN_" + Reason(code - CUT_REGEN).name
    return Reason(code).name


@dataclass(slots=True)
class PlantLimits:
    """What the controller last published, decoded from its frames (magnitudes ≥ 0; A, W)."""

    discharge_a: float = 0.0
    charge_a: float = 0.0
    discharge_w: float = 0.0
    charge_w: float = 0.0
    reason: int = int(Reason.CONTROLLER_FAULT)
    status: int = 2
    motor_rms_a: list[float] = field(default_factory=list)
    motor_reason: list[int] = field(default_factory=list)
    inverter_dc_a: list[float] = field(default_factory=list)
    inverter_dc_brake_a: list[float] = field(default_factory=list)
    inverter_ac_peak_a: list[float] = field(default_factory=list)
    inverter_ac_brake_peak_a: list[float] = field(default_factory=list)


_KIND_POWER = 4
_KIND_MOTOR = 5


def _signal_bits(decode: DecodeFn, length: int) -> int:
    """Mask (payload read as a little-endian integer) of the bits ``decode`` reads: a bit is in
    it when setting it alone changes a decoded value (every bit of a signal field does)."""
    zero = decode(bytes(length))
    mask = 0
    for bit in range(8 * length):
        if decode((1 << bit).to_bytes(length, "little")) != zero:
            mask |= 1 << bit
    return mask


class LimitDecoder:
    """Decodes the controller's output frames into a :class:`PlantLimits` (compiled decoders).

    A frame whose decoded signal bits equal the previous frame's of the same ID is not decoded
    again (the rolling counter and CRC change every tick, the limits rarely): the same values.
    """

    def __init__(self, settings: Settings, db: Database) -> None:
        n = len(settings.motor.units)
        self.limits = PlantLimits(
            motor_rms_a=[0.0] * n, motor_reason=[int(Reason.CONTROLLER_FAULT)] * n,
            inverter_dc_a=[0.0] * n, inverter_dc_brake_a=[0.0] * n,
            inverter_ac_peak_a=[0.0] * n, inverter_ac_brake_peak_a=[0.0] * n)
        src = settings.source
        #: frame key (bit 31 = extended) -> (kind, motor index, decoder, signal-bit mask, DLC)
        self._handlers: dict[int, tuple[int, int, DecodeFn, int, int]] = {}
        pm = find_message(db, "PowerLimits", src, "sim PowerLimits")
        power = compile_decoder(pm, ["DischargeCurrentLimit", "ChargeCurrentLimit",
                                     "DischargePowerLimit", "ChargePowerLimit",
                                     "ActiveConstraint", "Status"])
        self._add(pm.frame_id, bool(pm.is_extended_frame), _KIND_POWER, 0, power, pm.length)
        mm = find_message(db, "MotorLimits", src, "sim MotorLimits")
        names = [u.name for u in settings.motor.units]
        motor = compile_decoder(mm, [f"MotorCurrentLimit{x}" for x in names]
                                + [f"MotorConstraint{x}" for x in names])
        self._add(mm.frame_id, bool(mm.is_extended_frame), _KIND_MOTOR, 0, motor, mm.length)
        node = {inv.name: inv.node_id for inv in settings.inverters}
        for kind, name in enumerate(("SetMaxDcCurrent", "SetMaxDcBrakeCurrent",
                                     "SetMaxAcCurrent", "SetMaxAcBrakeCurrent")):
            m = find_message(db, name, src, f"sim {name}")
            dec = compile_decoder(m, [m.signals[0].name])
            for k, unit in enumerate(settings.motor.units):
                self._add(m.frame_id | node[unit.inverter], True, kind, k, dec, m.length)
        self._n = n
        #: Last decoded signal bits per frame key: frames with the same bits are not decoded.
        self._last: dict[int, int] = {}

    def _add(self, frame_id: int, extended: bool, kind: int, k: int, decode: DecodeFn,
             length: int) -> None:
        key = frame_id | EXTENDED_FLAG if extended else frame_id
        self._handlers[key] = (kind, k, decode, _signal_bits(decode, length), length)

    def update(self, frames: list[can.Message]) -> None:
        """Apply every recognised frame of this tick (others are ignored)."""
        lim = self.limits
        last = self._last
        handlers = self._handlers
        for f in frames:
            fid = f.arbitration_id
            key = fid | EXTENDED_FLAG if f.is_extended_id else fid
            h = handlers.get(key)
            if h is None:
                continue
            kind, k, decode, mask, length = h
            data = f.data
            if len(data) == length:
                bits = int.from_bytes(data, "little") & mask
                if last.get(key) == bits:
                    continue  # the same signal values as the last frame of this ID
                last[key] = bits
            else:
                last.pop(key, None)
            values = decode(bytes(data))
            if kind == _KIND_POWER:
                d, c, pd, pc, r, st = values
                lim.discharge_a, lim.charge_a = d, c
                lim.discharge_w, lim.charge_w = pd * 1000.0, pc * 1000.0
                lim.reason, lim.status = int(r), int(st)
            elif kind == _KIND_MOTOR:
                n = self._n
                for j in range(n):
                    lim.motor_rms_a[j] = values[j]
                    lim.motor_reason[j] = int(values[n + j])
            else:
                value = abs(values[0])
                if kind == 0:
                    lim.inverter_dc_a[k] = value
                elif kind == 1:
                    lim.inverter_dc_brake_a[k] = value
                elif kind == 2:
                    lim.inverter_ac_peak_a[k] = value
                else:
                    lim.inverter_ac_brake_peak_a[k] = value


class Powertrain:
    """n identical motor + inverter units on one DC link (see the module docstring)."""

    def __init__(self, cfg: PowertrainSim, n_motors: int, peak_to_rms: float,
                 gear_ratio: float, wheel_radius_m: float) -> None:
        self.cfg = cfg
        self.n = n_motors
        self.peak_to_rms = peak_to_rms
        self._w_per_mps = gear_ratio / wheel_radius_m  # motor rad/s per vehicle m/s
        self._kt = cfg.torque_constant_nm_per_a_rms
        self._p_max = cfg.max_power_kw * 1000.0
        self._w_max = cfg.max_speed_rpm * math.pi / 30.0
        self._eta = cfg.inverter_efficiency
        self.torque_nm = [0.0] * n_motors
        self.i_rms_a = [0.0] * n_motors
        self.p_dc_w = [0.0] * n_motors
        self.i_dc_a = [0.0] * n_motors
        self.loss_w = [0.0] * n_motors
        self.iron_loss_w = 0.0
        self.pack_current_a = 0.0
        self.speed_rpm = 0.0
        #: Why the delivered torque is below the (envelope-clipped) request: reason code or −1.
        self.cut = [CUT_NONE] * n_motors
        self._cs = [0.0] * n_motors  # per-tick scratch: copper-loss coefficient, clipped flag
        self._fixed = [False] * n_motors

    def _torque(self, p_w: float, w: float, c: float, p_fe: float) -> float:
        x = p_w * self._eta if p_w >= 0.0 else p_w / self._eta
        disc = w * w - 4.0 * c * (p_fe - x)
        return (-w + math.sqrt(max(disc, 0.0))) / (2.0 * c)

    def drive(self, torque_request_nm: float, v_mps: float, pack: DcSource, lim: PlantLimits,
              winding_c: list[float], charge_reason: int) -> None:
        """Deliver what the limits allow of ``torque_request_nm`` per motor (results in attrs).

        ``cut[k]``: the reason code of the limit that reduced motor k's torque (+CUT_REGEN on the
        charge side; the MotorLimits reason for the RMS limit), CUT_NONE if none did.
        (Per tick: the helpers are inlined and min()/max() written as comparisons with the same
        results — the first argument wins ties — so the arithmetic is that of the helpers.)
        """
        charge_cut = CUT_REGEN + charge_reason
        w = v_mps * self._w_per_mps
        rpm = w * 30.0 / math.pi
        self.speed_rpm = rpm
        p_fe = self.cfg.iron_loss_w_per_krpm2 * (rpm / 1000.0) ** 2
        self.iron_loss_w = p_fe
        t_req = self._clipped_request(torque_request_nm, w)
        self._motor_powers(t_req, w, p_fe, lim, winding_c, charge_cut)
        v = self._dc_link(pack, lim, w, p_fe, charge_cut)
        self._currents_and_losses(v, w)

    def _clipped_request(self, torque_request_nm: float, w: float) -> float:
        """The request (N·m) clipped to the torque envelope at ``w`` rad/s (the power limit above
        the base speed)."""
        t_max = self.cfg.max_torque_nm
        if w >= self._w_max:
            env = 0.0
        elif w > 1e-6:
            q = self._p_max / w
            env = q if q < t_max else t_max
        else:
            env = t_max
        t_req = torque_request_nm if torque_request_nm < env else env
        if not t_req > -env:
            t_req = -env
        return t_req

    def _motor_powers(self, t_req: float, w: float, p_fe: float, lim: PlantLimits,
                      winding_c: list[float], charge_cut: int) -> None:
        """Per motor: torque within the AC / RMS current limits and its share of the pack's
        power limits; DC power (W) and the cut reason (into ``torque_nm``, ``p_dc_w``, ``cut``)."""
        n = self.n
        cfg = self.cfg
        motoring = t_req >= 0.0
        p_share_dis = lim.discharge_w / n
        p_share_chg = lim.charge_w / n
        ac = lim.inverter_ac_peak_a if motoring else lim.inverter_ac_brake_peak_a
        rms = lim.motor_rms_a
        kt = self._kt
        kt2 = kt * kt
        eta = self._eta
        r_ph, alpha = cfg.phase_resistance_ohm, cfg.resistance_alpha_per_k
        peak_to_rms = self.peak_to_rms
        cs = self._cs
        p = self.p_dc_w
        t = self.torque_nm
        cut = self.cut
        for k in range(n):
            c = cs[k] = 3.0 * (r_ph * (1.0 + alpha * (winding_c[k] - 20.0))) / kt2  # _c()
            i_ac = ac[k] * peak_to_rms
            i_lim = rms[k]
            if i_ac < i_lim:
                i_lim = i_ac
            tk, ck = t_req, CUT_NONE
            t_lim = kt * i_lim
            if abs(tk) > t_lim:
                tk = math.copysign(t_lim, tk)
                ck = lim.motor_reason[k]
            mech = tk * w + c * tk * tk + p_fe  # _power()
            pk = mech / eta if mech >= 0.0 else mech * eta
            if pk > p_share_dis:
                pk, ck = p_share_dis, lim.reason
                tk = self._torque(pk, w, c, p_fe)
            elif pk < -p_share_chg:
                pk, ck = -p_share_chg, charge_cut
                tk = self._torque(pk, w, c, p_fe)
            t[k], p[k], cut[k] = tk, pk, ck

    def _dc_link(self, pack: DcSource, lim: PlantLimits, w: float, p_fe: float,
                 charge_cut: int) -> float:
        """DC link: V = E − R ΣI, I_k = P_k / V; clip the inverter currents (A) to the inverter
        and pack shares, re-solving V with the clipped ones fixed. The link voltage (V)."""
        n = self.n
        p = self.p_dc_w
        t = self.torque_nm
        cut = self.cut
        cs = self._cs
        e, r = pack.emf_and_resistance()
        p_tot = sum(p)
        disc = e * e - 4.0 * r * p_tot
        v = 0.5 * (e + math.sqrt(disc)) if disc > 0.0 else 0.5 * e
        cap_dis = lim.discharge_a / n
        cap_chg = lim.charge_a / n
        inv_dc, inv_dcb = lim.inverter_dc_a, lim.inverter_dc_brake_a
        i_dc = self.i_dc_a
        fixed = self._fixed
        any_fixed = False
        i_fixed = 0.0
        for k in range(n):
            fixed[k] = False
            ik = p[k] / v
            cap = inv_dc[k]
            if cap_dis < cap:
                cap = cap_dis
            bcap = inv_dcb[k]
            if cap_chg < bcap:
                bcap = cap_chg
            if ik > cap:
                fixed[k], i_fixed, any_fixed = True, i_fixed + cap, True
                i_dc[k] = cap
                cut[k] = lim.reason
            elif ik < -bcap:
                fixed[k], i_fixed, any_fixed = True, i_fixed - bcap, True
                i_dc[k] = -bcap
                cut[k] = charge_cut
        if any_fixed:
            p_free = 0.0  # sum() of the free powers (0 + x == 0.0 + x for every float x)
            for k in range(n):
                if not fixed[k]:
                    p_free = p_free + p[k]
            b = e - r * i_fixed
            disc = b * b - 4.0 * r * p_free
            v = 0.5 * (b + math.sqrt(disc)) if disc > 0.0 else 0.5 * b
            for k in range(n):
                if fixed[k]:
                    p[k] = v * i_dc[k]
                    t[k] = self._torque(p[k], w, cs[k], p_fe)
        return v

    def _currents_and_losses(self, v: float, w: float) -> None:
        """The free motors' DC currents at link voltage ``v``; RMS phase currents (A), losses (W)
        and the pack current (A, discharge positive)."""
        n = self.n
        p = self.p_dc_w
        t = self.torque_nm
        kt = self._kt
        fixed = self._fixed
        i_dc = self.i_dc_a
        i_tot = 0.0
        i_rms = self.i_rms_a
        loss = self.loss_w
        for k in range(n):
            if not fixed[k]:
                i_dc[k] = p[k] / v
            i_tot += i_dc[k]
            tk = t[k]
            i_rms[k] = abs(tk) / kt
            loss[k] = abs(p[k] - tk * w)
        self.pack_current_a = i_tot
