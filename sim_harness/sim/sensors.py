"""The plant's CAN frames: BMS, inverters, sensor node — rates, noise, offsets, DBC quantisation.

Encoding gives the bytes of the compiled encoder of :mod:`controller.can_codec` (same bytes as
:class:`sim_harness.frames.FrameFactory`: every signal of the message, rounded to its raw step and
saturated at the DBC range, Orion checksum in byte 7; a test checks both agree), per tick through
the positional struct encoders of :mod:`sim_harness.sim.struct_encoder`. The closed loop takes the
frames of a tick as ``(arbitration_id, is_extended, data)`` (:meth:`SensorFrames.build_raw`: no
:class:`can.Message` per frame; the controller ingests and the candump writer writes the fields)
with the tick's noise draws reserved in one call.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from cantools.database.can import Database

from controller.can_codec import EncodeFn, compile_encoder
from controller.can_crc import orion_checksum
from controller.config.settings import Settings
from controller.errors import ConfigError
from sim_harness.sim.config import SensorSim
from sim_harness.sim.struct_encoder import PositionalEncodeFn, compile_struct_encoder

#: A frame to send: ``(arbitration_id, is_extended, data)``.
RawTx = tuple[int, bool, bytes | bytearray]



def orion_sealed(frame_id: int, data: bytes | bytearray) -> bytearray:
    """A copy of ``data`` with the Orion BMS checksum in its last byte."""
    buf = bytearray(data)
    buf[-1] = orion_checksum(frame_id, buf)
    return buf

class Encoder:
    """One DBC message (all signals, DBC order) → payload bytes.

    ``constants``: signals the simulator always sends with one value; :attr:`encode_varying`
    takes the others positionally (:func:`compile_struct_encoder`, the per-tick path).
    """

    def __init__(self, db: Database, name: str, node_id: int = 0,
                 constants: Mapping[str, float] | None = None) -> None:
        m = db.get_message_by_name(name)
        self.names = [s.name for s in m.signals]
        self.frame_id = m.frame_id | node_id
        self.is_extended = bool(m.is_extended_frame)
        self._encode: EncodeFn = compile_encoder(m, self.names)
        self._orion = "BMS_Checksum" in self.names
        consts = dict(constants or {})
        if self._orion:
            consts.setdefault("BMS_Checksum", 0.0)  # byte 7 is set after encoding
        self.varying = [n for n in self.names if n not in consts]
        self.encode_varying: PositionalEncodeFn = compile_struct_encoder(
            m, self.varying, consts, reference=self._encode)

    def payload(self, values: Sequence[float]) -> bytes | bytearray:
        """The data bytes of ``values`` (physical, in ``names`` order; Orion checksum set)."""
        data = self._encode(values)
        return orion_sealed(self.frame_id, data) if self._orion else data


class Noise:
    """Seeded standard-normal draws, generated in blocks (cheaper than one call per draw)."""

    def __init__(self, seed: int, block: int = 8192) -> None:
        self._rng = np.random.default_rng(seed)
        self._block = block
        self._buf: list[float] = []
        self._i = 0

    def gauss(self, mu: float, sigma: float) -> float:
        """One draw of N(mu, sigma²)."""
        i = self._i
        if i >= len(self._buf):
            self._buf = self._rng.standard_normal(self._block).tolist()
            i = 0
        self._i = i + 1
        return mu + sigma * self._buf[i]

    def take(self, n: int) -> tuple[list[float], int]:
        """Reserve the next ``n`` standard-normal draws: ``(buf, i)`` with them in
        ``buf[i:i + n]`` — the same sequence ``gauss`` would give, one call per tick."""
        i = self._i
        buf = self._buf
        if i + n > len(buf):
            buf = buf[i:]
            while len(buf) < n:
                buf += self._rng.standard_normal(self._block).tolist()
            self._buf = buf
            i = 0
        self._i = i + n
        return buf, i


def _divider(rate_hz: float, period_s: float) -> int:
    return max(1, round(1.0 / (rate_hz * period_s)))


class SensorFrames:
    """Schedules and fills the input frames of one tick from the plant's true state."""

    def __init__(self, settings: Settings, db: Database, cfg: SensorSim, seed: int) -> None:
        period = settings.loop.period_s
        self.cfg = cfg
        self.rng = Noise(seed)
        self.pack = Encoder(db, "BMS_PackState", constants={"Relay_State": 1.0})
        self.limits = Encoder(db, "BMS_Limits")
        self.cells = Encoder(db, "BMS_CellVoltages")
        self.sensors = Encoder(db, "VehicleSensors")
        node = {inv.name: inv.node_id for inv in settings.inverters}
        self.inv = [(Encoder(db, "ERPM_Duty_InputVoltage", node[u.inverter],
                             constants={"Duty": 0.0}),
                     Encoder(db, "AC_DC_Current", node[u.inverter]),
                     Encoder(db, "Temperatures_Fault", node[u.inverter],
                             constants={"Fault_Code": 0.0}))
                    for u in settings.motor.units]
        self.div_pack = _divider(cfg.bms_pack_hz, period)
        self.div_slow = _divider(cfg.bms_slow_hz, period)
        self.div_inv = _divider(cfg.inverter_fast_hz, period)
        self.div_inv_t = _divider(cfg.inverter_temps_hz, period)
        self.div_sens = _divider(cfg.vehicle_sensors_hz, period)
        self.pole_pairs = settings.motor.pole_pairs
        self.raw_frames: list[RawTx] = []
        # build_raw() fills the signals positionally, and seals the three BMS messages (their
        # BMS_Checksum) and nothing else: the DBCs must have this layout.
        layout = {
            self.pack: ["Pack_Current", "Pack_Inst_Voltage", "Pack_SOC", "Relay_State",
                        "BMS_Checksum"],
            self.limits: ["Pack_DCL", "Pack_CCL", "High_Temperature", "Low_Temperature",
                          "BMS_Checksum"],
            self.cells: ["Low_Cell_Voltage", "High_Cell_Voltage", "Avg_Cell_Voltage",
                         "BMS_Checksum"],
            self.sensors: ["CoolantTempRL", "CoolantTempRR", "AmbientTemp", "VehicleSpeed"],
        }
        for spd, cur, tmp in self.inv:
            layout[spd] = ["ERPM", "Duty", "Input_Voltage"]
            layout[cur] = ["AC_Current", "DC_Current"]
            layout[tmp] = ["Controller_Temp", "Motor_Temp", "Fault_Code"]
        for enc, names in layout.items():
            if enc.names != names:
                raise ConfigError(f"{settings.source}: DBC message with signals {enc.names}"
                                  f" does not have the layout the simulator sends ({names})")
        # per message: (frame ID, extended, varying-signal encoder), built into the tick's
        # tuples in build_raw without a method call
        self._inv_raw = [tuple((e.frame_id, e.is_extended, e.encode_varying) for e in encs)
                         for encs in self.inv]
        self._pack_raw, self._limits_raw, self._cells_raw, self._sensors_raw = (
            (e.frame_id, e.is_extended, e.encode_varying)
            for e in (self.pack, self.limits, self.cells, self.sensors))

    def build_raw(self, k: int, plant: PlantView) -> list[RawTx]:
        """The frames of tick ``k`` as ``(arbitration_id, is_extended, data)`` (same list object
        every call): the closed loop's path, no :class:`can.Message` per frame."""
        cfg = self.cfg
        out = self.raw_frames
        out.clear()
        pack = k % self.div_pack == 0
        slow = k % self.div_slow == 0
        fast = k % self.div_inv == 0
        temps = k % self.div_inv_t == 0
        sens = k % self.div_sens == 0
        n_draws = 2 * pack + 4 * slow + (2 * fast + 2 * temps) * len(self.inv) + 4 * sens
        if n_draws == 0:
            return out
        z, i = self.rng.take(n_draws)
        data: bytes | bytearray
        # the noise draws in the order of the fields below (the order gauss() was called in)
        if pack:
            p_id, p_ext, p_enc = self._pack_raw
            data = p_enc(
                plant.pack_current_a + cfg.pack_current_offset_a
                + cfg.pack_current_noise_a * z[i],
                plant.pack_voltage_v + cfg.pack_voltage_offset_v
                + cfg.pack_voltage_noise_v * z[i + 1],
                plant.bms_soc_pct)
            out.append((p_id, p_ext, orion_sealed(p_id, data)))
            i += 2
        if slow:
            l_id, l_ext, l_enc = self._limits_raw
            v_id, v_ext, v_enc = self._cells_raw
            tn = cfg.temp_noise_c
            data = l_enc(plant.bms_dcl_a, plant.bms_ccl_a, plant.cell_temp_max_c + tn * z[i],
                         plant.cell_temp_min_c + tn * z[i + 1])
            out.append((l_id, l_ext, orion_sealed(l_id, data)))
            cn = cfg.cell_voltage_noise_v
            data = v_enc(plant.cell_v_min + cn * z[i + 2], plant.cell_v_max + cn * z[i + 3],
                         plant.cell_v_mean)
            out.append((v_id, v_ext, orion_sealed(v_id, data)))
            i += 4
        if fast or temps:
            erpm = plant.motor_rpm * self.pole_pairs
            for m, ((a_id, a_ext, spd), (c_id, c_ext, cur), (t_id, t_ext, tmp)) in \
                    enumerate(self._inv_raw):
                if fast:
                    out.append((a_id, a_ext, spd(erpm, plant.pack_voltage_v)))
                    out.append((c_id, c_ext, cur(
                        plant.phase_peak_a[m] + cfg.phase_current_noise_a * z[i],
                        plant.inverter_dc_a[m] + cfg.dc_current_noise_a * z[i + 1])))
                    i += 2
                if temps:
                    tn = cfg.temp_noise_c
                    out.append((t_id, t_ext, tmp(
                        plant.inverter_temp_c[m] + tn * z[i],
                        plant.motor_sensor_temp_c[m] + cfg.motor_temp_offset_c + tn * z[i + 1])))
                    i += 2
        if sens:
            s_id, s_ext, s_enc = self._sensors_raw
            c = plant.coolant_temp_c
            tn = cfg.temp_noise_c
            out.append((s_id, s_ext, s_enc(
                c + cfg.coolant_offset_rl_c + tn * z[i],
                c + cfg.coolant_offset_rr_c + tn * z[i + 1],
                plant.ambient_temp_c + tn * z[i + 2],
                max(0.0, plant.speed_mps + cfg.speed_noise_mps * z[i + 3]))))
        return out


class PlantView:
    """The true plant quantities the frames report (plain attributes, SI, discharge +)."""

    __slots__ = ("ambient_temp_c", "bms_ccl_a", "bms_dcl_a", "bms_soc_pct", "cell_temp_max_c",
                 "cell_temp_min_c", "cell_v_max", "cell_v_mean", "cell_v_min", "coolant_temp_c",
                 "inverter_dc_a", "inverter_temp_c", "motor_rpm", "motor_sensor_temp_c",
                 "pack_current_a", "pack_voltage_v", "phase_peak_a", "speed_mps")

    def __init__(self, n_motors: int) -> None:
        self.pack_current_a = 0.0
        self.pack_voltage_v = 0.0
        self.bms_soc_pct = 0.0
        self.bms_dcl_a = 0.0
        self.bms_ccl_a = 0.0
        self.cell_temp_max_c = self.cell_temp_min_c = 25.0
        self.cell_v_min = self.cell_v_max = self.cell_v_mean = 3.6
        self.motor_rpm = 0.0
        self.phase_peak_a = [0.0] * n_motors
        self.inverter_dc_a = [0.0] * n_motors
        self.inverter_temp_c = [25.0] * n_motors
        self.motor_sensor_temp_c = [25.0] * n_motors
        self.coolant_temp_c = 25.0
        self.ambient_temp_c = 25.0
        self.speed_mps = 0.0

