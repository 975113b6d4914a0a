"""Encoding of the frames the controller sends: our limits and estimates, and the DTI commands.

Every frame is a preallocated :class:`can.Message` whose ``data`` and ``timestamp`` are replaced
each tick; encoding uses compiled encoders (values saturate to the DBC range, never wrap).
``PowerLimits`` and ``MotorLimits`` carry a 4-bit rolling counter and a CRC-8/SAE-J1850 over
bytes 0..6 in byte 7 (see ``docs/can.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import can
from cantools.database.can import Database, Message

from controller.can_codec import EncodeFn, compile_encoder, compile_encoder_int, field_layout
from controller.can_crc import with_crc8_in_byte7
from controller.config.settings import Settings
from controller.errors import ConfigError
from controller.runtime.dbc import find_message


@dataclass
class _Frame:
    message: Message
    can_msg: can.Message
    encode: EncodeFn
    names: list[str]
    #: -1 where the DBC wants the value negative (DTI v2.5 brake currents are ≤ 0), else +1.
    sign: float = 1.0


def _frame(
    db: Database, name: str, frame_id: int | None, source: str, channel: str = "can0"
) -> _Frame:
    message = find_message(db, name, source, f"dbc output {name}")
    names = [s.name for s in message.signals]
    fid = message.frame_id if frame_id is None else frame_id
    can_msg = can.Message(
        arbitration_id=fid,
        is_extended_id=bool(message.is_extended_frame),
        data=bytes(message.length),
        is_rx=False,
        channel=channel,
    )
    # Command frames carry one limit: round toward zero so the sent limit never exceeds ours.
    encode = compile_encoder(message, names, toward_zero=names if len(names) == 1 else ())
    first = message.signals[0]
    sign = -1.0 if first.maximum is not None and float(first.maximum) <= 0.0 else 1.0
    return _Frame(message, can_msg, encode, names, sign)


def _check_sealed_layout(message: Message, source: str) -> None:
    """The layout the per-tick sealing assumes (``with_crc8_in_byte7`` and the counter OR): 8
    bytes, ``Checksum`` = byte 7 (little-endian, 8 bits), ``Counter`` a raw 4-bit little-endian
    unsigned field with scale 1 and offset 0, and no other signal reaching into byte 7."""
    names = {sg.name for sg in message.signals}
    if message.length != 8 or not {"Checksum", "Counter"} <= names:
        raise ConfigError(f"{source}: dbc output {message.name} must be 8 bytes with Counter and"
                          f" Checksum signals (the powerctl frame layout, docs/can.md)")
    crc = field_layout(message, message.get_signal_by_name("Checksum"))
    counter = field_layout(message, message.get_signal_by_name("Counter"))
    if crc.big_endian or crc.shift != 56 or crc.length != 8:
        raise ConfigError(f"{source}: {message.name}.Checksum must be byte 7 (start bit 56, 8 bits,"
                          f" little-endian)")
    if (counter.big_endian or counter.signed or counter.length != 4 or counter.scale != 1.0
            or counter.offset != 0.0 or counter.raw_min != 0 or counter.raw_max != 15):
        raise ConfigError(f"{source}: {message.name}.Counter must be a raw 4-bit little-endian"
                          f" unsigned signal (scale 1, offset 0, range 0..15)")
    for sg in message.signals:
        if sg.name == "Checksum":
            continue
        f = field_layout(message, sg)
        # the highest byte index the field touches (big-endian: bit 0 of the integer is byte 7)
        top_byte = (f.shift + f.length - 1) // 8 if not f.big_endian else 7 - f.shift // 8
        if top_byte >= 7:
            raise ConfigError(f"{source}: {message.name}.{sg.name} reaches into byte 7, which"
                              f" carries the checksum")


class OutputFrames:
    """Builds this tick's output frames from the published values."""

    def __init__(self, settings: Settings, db: Database) -> None:
        src, ch = settings.source, settings.bus.channel
        self.power = _frame(db, "PowerLimits", None, src, ch)
        self.motor = _frame(db, "MotorLimits", None, src, ch)
        self.estimator = _frame(db, "EstimatorState", None, src, ch)
        self.energy = _frame(db, "EnergyAdvisory", None, src, ch)
        limits = [
            "DischargeCurrentLimit",
            "ChargeCurrentLimit",
            "DischargePowerLimit",
            "ChargePowerLimit",
        ]
        self._power_enc = compile_encoder_int(
            self.power.message,
            [*limits, "ActiveConstraint", "Status", "Counter"],
            toward_zero=limits,
        )
        motor_names = [u.name for u in settings.motor.units]
        slots = [
            sg.name[len("MotorCurrentLimit") :]
            for sg in self.motor.message.signals
            if sg.name.startswith("MotorCurrentLimit")
        ]
        for k, name in enumerate(motor_names):
            if name not in slots:
                raise ConfigError(
                    f"{src}: motor.units[{k}].name = '{name}' has no MotorCurrentLimit{name} slot"
                    f" in MotorLimits (the unit name selects the slot; expected one of:"
                    f" {', '.join(slots)})"
                )
        self._motor_signals: list[str] = []
        for n in motor_names:
            self._motor_signals += [f"MotorCurrentLimit{n}"]
        for n in motor_names:
            self._motor_signals += [f"MotorConstraint{n}"]
        for frame in (self.power, self.motor):
            _check_sealed_layout(frame.message, src)
        # The motor limits rarely change between ticks: their payload is cached and only the
        # rolling counter (a little-endian unsigned field) is OR-ed in each tick.
        counter = field_layout(self.motor.message, self.motor.message.get_signal_by_name("Counter"))
        self._motor_counter_shift = counter.shift
        self._motor_enc = compile_encoder_int(
            self.motor.message,
            self._motor_signals,
            toward_zero=self._motor_signals[: len(motor_names)],
        )
        self._motor_payload = -1  # not encoded yet
        est_names = ["SocEstimate", "SocSigma", "OcvEstimate", "ModelHealth"]
        for n in motor_names:
            est_names += [f"WindingTemp{n}", f"ThermalMargin{n}"]
        self._est_enc = compile_encoder(self.estimator.message, est_names)
        self._energy_enc = compile_encoder(
            self.energy.message,
            [
                "SustainablePower",
                "RemainingEnergy",
                "RemainingRange",
                "RemainingLaps",
                "EnergyPerDistance",
            ],
        )
        node = {inv.name: inv.node_id for inv in settings.inverters}
        protocol = {inv.name: inv.protocol for inv in settings.inverters}
        self.inverter_frames: list[tuple[_Frame, _Frame, _Frame, _Frame]] = []
        #: motor index of each entry of inverter_frames
        self.inverter_units: list[int] = []
        for k, unit in enumerate(settings.motor.units):
            if protocol[unit.inverter] != "dti":
                continue
            self.inverter_units.append(k)
            nid = node[unit.inverter]
            frames = tuple(
                _frame(db, name, db.get_message_by_name(name).frame_id | nid, src, ch)
                for name in (
                    "SetMaxDcCurrent",
                    "SetMaxDcBrakeCurrent",
                    "SetMaxAcCurrent",
                    "SetMaxAcBrakeCurrent",
                )
            )
            self.inverter_frames.append(frames)  # type: ignore[arg-type]
        self._counter = 0
        self._values8 = [0.0] * 7
        self._motor_values = [math.nan] * len(self._motor_signals)
        self._est_values = [0.0] * len(est_names)
        self.tick_frames: list[can.Message] = [self.power.can_msg, self.motor.can_msg]
        refresh = {inv.name: inv.command_refresh_s for inv in settings.inverters}
        # Per inverter: the refresh period in ticks (counted, so the schedule does not depend on
        # the clock's absolute value) and the ticks since each command frame was last sent.
        period = settings.loop.period_s
        self._refresh_ticks = [
            max(1, round(refresh[settings.motor.units[k].inverter] / period))
            for k in self.inverter_units
        ]
        #: Per inverter: the tick each command frame was last sent, and when one is next due.
        self._tick = 0
        self._sent_tick = [[-(1 << 30)] * 4 for _ in self.inverter_frames]
        self._next_due = [0] * len(self.inverter_frames)
        self._last_values = [[math.nan] * 4 for _ in self.inverter_frames]
        self.slow_frames: list[can.Message] = [self.estimator.can_msg, self.energy.can_msg]

    def force_commands(self) -> None:
        """Send every command frame on the next encode (e.g. the shutdown frame)."""
        for j, sent in enumerate(self._sent_tick):
            sent[:] = [-(1 << 30)] * len(sent)
            self._next_due[j] = 0
        for last in self._last_values:
            last[:] = [math.nan] * len(last)

    def encode_limits(
        self,
        now_s: float,
        discharge_a: float,
        charge_a: float,
        discharge_kw: float,
        charge_kw: float,
        reason: int,
        status: int,
        motor_a: list[float],
        motor_reason: list[int],
        inverter_dc_a: list[float],
        inverter_dc_brake_a: list[float],
        inverter_ac_peak_a: list[float],
    ) -> list[can.Message]:
        """Fill the per-tick frames; return them (the same list object every tick)."""
        self._counter = (self._counter + 1) & 0xF
        v = self._values8
        v[0], v[1], v[2], v[3] = discharge_a, charge_a, discharge_kw, charge_kw
        v[4], v[5], v[6] = reason, status, self._counter
        pm = self.power.can_msg
        pm.data = bytearray(with_crc8_in_byte7(self._power_enc(v)))
        pm.timestamp = now_s
        mv = self._motor_values
        n_m = len(motor_a)
        changed = self._motor_payload < 0
        for k in range(n_m):
            a, r = motor_a[k], motor_reason[k]
            if a != mv[k] or r != mv[n_m + k]:  # NaN always counts as changed
                mv[k] = a
                mv[n_m + k] = r
                changed = True
        if changed:
            self._motor_payload = self._motor_enc(mv)
        mm = self.motor.can_msg
        mm.data = bytearray(
            with_crc8_in_byte7(self._motor_payload | (self._counter << self._motor_counter_shift))
        )
        mm.timestamp = now_s
        frames = self.tick_frames
        del frames[2:]
        tick = self._tick = self._tick + 1
        for j, k in enumerate(self.inverter_units):
            # A command goes out when its value changes (a decrease reaches the inverter at
            # once) and at least every command_refresh_s; an unchanged value is not re-encoded.
            last = self._last_values[j]
            dc, dcb, ac = inverter_dc_a[k], inverter_dc_brake_a[k], inverter_ac_peak_a[k]
            if dc == last[0] and dcb == last[1] and ac == last[2] and tick < self._next_due[j]:
                continue  # the usual tick: nothing changed, no refresh due
            sent = self._sent_tick[j]
            every = self._refresh_ticks[j]
            for i, frame in enumerate(self.inverter_frames[j]):
                value = dc if i == 0 else (dcb if i == 1 else ac)
                due = tick - sent[i] >= every
                if value == last[i] and not due:
                    continue
                last[i] = value
                data = frame.encode((frame.sign * value,))
                msg = frame.can_msg
                if due or data != msg.data:
                    msg.data = bytearray(data)
                    msg.timestamp = now_s
                    sent[i] = tick
                    frames.append(msg)
            self._next_due[j] = min(sent) + every
        return frames

    def encode_slow(
        self,
        now_s: float,
        soc_pct: float,
        soc_sigma_pct: float,
        ocv_v: float,
        health: int,
        winding_c: list[float],
        margin_k: list[float],
        sustainable_kw: float,
        remaining_kwh: float,
        range_km: float,
        laps: float,
        wh_per_km: float,
    ) -> list[can.Message]:
        """Fill the estimator-rate frames; return them (the same list object every call)."""
        ev = self._est_values
        ev[0], ev[1], ev[2], ev[3] = soc_pct, soc_sigma_pct, ocv_v, health
        for k in range(len(winding_c)):
            ev[4 + 2 * k] = winding_c[k]
            ev[5 + 2 * k] = margin_k[k]
        em = self.estimator.can_msg
        em.data = bytearray(self._est_enc(ev))
        em.timestamp = now_s
        gm = self.energy.can_msg
        gm.data = bytearray(
            self._energy_enc((sustainable_kw, remaining_kwh, range_km, laps, wh_per_km))
        )
        gm.timestamp = now_s
        return self.slow_frames
