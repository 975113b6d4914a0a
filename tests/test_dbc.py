"""Our three DBC files (dbc/) and the CAN checksums (controller/can_crc.py).

Byte-level expectations are computed by hand from the protocol facts documented in docs/can.md,
so a layout change in a DBC that moves a signal fails here, not on the car.
"""

from __future__ import annotations

import math
from pathlib import Path

import cantools
import pytest
from cantools.database.can import Database, Message, Signal
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.can_crc import crc8_sae_j1850, orion_checksum
from tests.can_helpers import decode_signals, load_dbc

DBC_DIR = Path(__file__).resolve().parents[1] / "dbc"
DBC_NAMES = ("orion_bms2", "dti_hv500", "powerctl")

ACTIVE_CONSTRAINT = {
    0: "NONE",
    1: "HARDWARE_PACK",
    2: "HARDWARE_MOTOR",
    3: "VOLTAGE_MIN",
    4: "VOLTAGE_MAX",
    5: "SOC_MIN",
    6: "SOC_MAX",
    7: "CELL_CURRENT",
    8: "CELL_TEMPERATURE",
    9: "MOTOR_THERMAL",
    10: "BMS_LIMIT",
    11: "ENERGY",
    12: "STALE_BMS_PACKSTATE",
    13: "STALE_BMS_LIMITS",
    14: "STALE_BMS_CELLVOLTAGES",
    15: "STALE_INVERTER_RL",
    16: "STALE_INVERTER_RR",
    17: "STALE_VEHICLE_SENSORS",
    18: "IMPLAUSIBLE_INPUT",
    19: "VOLTAGE_NOT_VALID",
    20: "CONTROLLER_FAULT",
    21: "SHUTDOWN",
    22: "TX_STALLED",
}

# (file, frame ID, extended, DLC, cycle time ms or None, signal names)
EXPECTED: dict[str, tuple[str, int, bool, int, int | None, set[str]]] = {
    "BMS_PackState": (
        "orion_bms2", 0x6B0, False, 8, 8,
        {"Pack_Current", "Pack_Inst_Voltage", "Pack_SOC", "Relay_State", "BMS_Checksum"},
    ),
    "BMS_Limits": (
        "orion_bms2", 0x6B1, False, 8, 104,
        {"Pack_DCL", "Pack_CCL", "High_Temperature", "Low_Temperature", "BMS_Checksum"},
    ),
    "BMS_CellVoltages": (
        "orion_bms2", 0x6B2, False, 8, 24,
        {"Low_Cell_Voltage", "High_Cell_Voltage", "Avg_Cell_Voltage", "BMS_Checksum"},
    ),
    "ERPM_Duty_InputVoltage": (
        "dti_hv500", 0x2000, True, 8, 100, {"ERPM", "Duty", "Input_Voltage"},
    ),
    "AC_DC_Current": ("dti_hv500", 0x2100, True, 8, 100, {"AC_Current", "DC_Current"}),
    "Temperatures_Fault": (
        "dti_hv500", 0x2200, True, 8, 100, {"Controller_Temp", "Motor_Temp", "Fault_Code"},
    ),
    "Id_Iq": ("dti_hv500", 0x2300, True, 8, 100, {"Id", "Iq"}),
    "IO_Status": (
        "dti_hv500", 0x2400, True, 8, 100,
        {
            "Throttle", "Brake",
            "Digital_Input_1", "Digital_Input_2", "Digital_Input_3", "Digital_Input_4",
            "Digital_Output_1", "Digital_Output_2", "Digital_Output_3", "Digital_Output_4",
            "Drive_Enable", "Capacitor_Temp_Limit", "DC_Current_Limit", "Drive_Enable_Limit",
            "IGBT_Accel_Temp_Limit", "IGBT_Temp_Limit", "Input_Voltage_Limit",
            "Motor_Accel_Temp_Limit", "Motor_Temp_Limit", "RPM_Min_Limit", "RPM_Max_Limit",
            "Power_Limit", "CAN_Map_Version",
        },
    ),
    "SetMaxAcCurrent": ("dti_hv500", 0x0800, True, 2, None, {"Max_AC_Current"}),
    "SetMaxAcBrakeCurrent": ("dti_hv500", 0x0900, True, 2, None, {"Max_AC_Brake_Current"}),
    "SetMaxDcCurrent": ("dti_hv500", 0x0A00, True, 2, None, {"Max_DC_Current"}),
    "SetMaxDcBrakeCurrent": ("dti_hv500", 0x0B00, True, 2, None, {"Max_DC_Brake_Current"}),
    "SetDriveEnable": ("dti_hv500", 0x0C00, True, 2, None, {"Drive_Enable"}),
    "PowerLimits": (
        "powerctl", 0x300, False, 8, 10,
        {
            "DischargeCurrentLimit", "ChargeCurrentLimit", "DischargePowerLimit",
            "ChargePowerLimit", "ActiveConstraint", "Status", "Counter", "Checksum",
        },
    ),
    "MotorLimits": (
        "powerctl", 0x301, False, 8, 10,
        {
            "MotorCurrentLimitRL", "MotorCurrentLimitRR", "MotorConstraintRL",
            "MotorConstraintRR", "Counter", "Checksum",
        },
    ),
    "EstimatorState": (
        "powerctl", 0x302, False, 8, 100,
        {
            "SocEstimate", "SocSigma", "OcvEstimate", "WindingTempRL", "WindingTempRR",
            "ThermalMarginRL", "ThermalMarginRR", "ModelHealth",
        },
    ),
    "EnergyAdvisory": (
        "powerctl", 0x303, False, 8, 100,
        {
            "SustainablePower", "RemainingEnergy", "RemainingRange", "RemainingLaps",
            "EnergyPerDistance",
        },
    ),
    "VehicleSensors": (
        "powerctl", 0x310, False, 8, 50,
        {"CoolantTempRL", "CoolantTempRR", "AmbientTemp", "VehicleSpeed"},
    ),
}


def _load(name: str) -> Database:
    return load_dbc(DBC_DIR / f"{name}.dbc")


DBS: dict[str, Database] = {name: _load(name) for name in DBC_NAMES}
ALL_MESSAGES: list[Message] = [m for db in DBS.values() for m in db.messages]


def _msg(name: str) -> Message:
    return DBS[EXPECTED[name][0]].get_message_by_name(name)


def _range(sig: Signal) -> tuple[float, float]:
    """The DBC physical range of ``sig`` (every signal in our files has one)."""
    assert sig.minimum is not None and sig.maximum is not None, sig.name
    return float(sig.minimum), float(sig.maximum)


def _choices(message: str, signal: str) -> dict[int, str]:
    sig = _msg(message).get_signal_by_name(signal)
    assert sig.choices is not None, f"{message}.{signal} has no value table"
    return {int(k): str(v) for k, v in sig.choices.items()}


# ---------------------------------------------------------------- loading and structure


@pytest.mark.parametrize("name", DBC_NAMES)
def test_loads_with_strict(name: str) -> None:
    db = cantools.database.load_file(str(DBC_DIR / f"{name}.dbc"), strict=True)
    assert isinstance(db, Database)
    assert len(db.messages) > 0


@pytest.mark.parametrize("name", DBC_NAMES)
def test_file_has_exactly_the_expected_messages(name: str) -> None:
    got = {m.name for m in DBS[name].messages}
    want = {msg for msg, spec in EXPECTED.items() if spec[0] == name}
    assert got == want


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_message_id_length_rate_and_signal_names(name: str) -> None:
    _, frame_id, extended, dlc, cycle_ms, signals = EXPECTED[name]
    msg = _msg(name)
    assert msg.frame_id == frame_id
    assert msg.is_extended_frame is extended
    assert msg.length == dlc
    assert msg.cycle_time == cycle_ms
    assert {s.name for s in msg.signals} == signals
    assert msg.comment, f"{name} has no comment"


@pytest.mark.parametrize("msg", ALL_MESSAGES, ids=lambda m: m.name)
def test_frame_fits_classic_can(msg: Message) -> None:
    assert msg.length <= 8
    bits = 0
    for sig in msg.signals:
        bits += sig.length
        lo, hi = _range(sig)
        assert lo < hi, sig.name
    assert bits <= 8 * msg.length


@pytest.mark.parametrize("name", ["orion_bms2", "dti_hv500"])
def test_vendor_files_are_big_endian(name: str) -> None:
    for msg in DBS[name].messages:
        for sig in msg.signals:
            assert sig.byte_order == "big_endian", f"{msg.name}.{sig.name}"


def test_powerctl_file_is_little_endian_standard_ids() -> None:
    for msg in DBS["powerctl"].messages:
        assert not msg.is_extended_frame
        assert msg.frame_id <= 0x7FF
        for sig in msg.signals:
            assert sig.byte_order == "little_endian", f"{msg.name}.{sig.name}"


def test_dti_ids_are_packet_shifted_with_node_zero() -> None:
    packets = {
        "ERPM_Duty_InputVoltage": 0x20, "AC_DC_Current": 0x21, "Temperatures_Fault": 0x22,
        "Id_Iq": 0x23, "IO_Status": 0x24, "SetMaxAcCurrent": 0x08,
        "SetMaxAcBrakeCurrent": 0x09, "SetMaxDcCurrent": 0x0A, "SetMaxDcBrakeCurrent": 0x0B,
        "SetDriveEnable": 0x0C,
    }
    for name, packet in packets.items():
        msg = DBS["dti_hv500"].get_message_by_name(name)
        assert msg.frame_id == packet << 8
        assert msg.frame_id & 0xFF == 0
        assert msg.comment is not None and "ORs the node ID" in msg.comment


# ---------------------------------------------------------------- byte-level layouts


def test_orion_packstate_bytes() -> None:
    msg = _msg("BMS_PackState")
    # -12.3 A -> int16 -123 = 0xFF85; 532.8 V -> 5328 = 0x14D0; 62.5 % -> 125 = 0x7D.
    data = msg.encode(
        {"Pack_Current": -12.3, "Pack_Inst_Voltage": 532.8, "Pack_SOC": 62.5,
         "Relay_State": 0x0123, "BMS_Checksum": 0xAB}
    )
    assert data == bytes([0xFF, 0x85, 0x14, 0xD0, 0x7D, 0x01, 0x23, 0xAB])
    decoded = decode_signals(msg, bytes([0x01, 0xF4, 0x0F, 0xA0, 0xC8, 0x00, 0x03, 0x00]))
    assert decoded["Pack_Current"] == pytest.approx(50.0)  # discharge positive
    assert decoded["Pack_Inst_Voltage"] == pytest.approx(400.0)
    assert decoded["Pack_SOC"] == pytest.approx(100.0)
    assert decoded["Relay_State"] == 3


def test_orion_limits_and_cells_bytes() -> None:
    data = _msg("BMS_Limits").encode(
        {"Pack_DCL": 300, "Pack_CCL": 45, "High_Temperature": 41, "Low_Temperature": -5,
         "BMS_Checksum": 0}
    )
    assert data == bytes([0x01, 0x2C, 0x2D, 0x00, 0x29, 0xFB, 0x00, 0x00])
    cell_frame = bytes([0x7D, 0x00, 0xA4, 0x10, 0x8F, 0xC0, 0x00, 0x00])
    cells = decode_signals(_msg("BMS_CellVoltages"), cell_frame)
    assert cells["Low_Cell_Voltage"] == pytest.approx(3.2)
    assert cells["High_Cell_Voltage"] == pytest.approx(4.2)
    assert cells["Avg_Cell_Voltage"] == pytest.approx(3.68)


def test_dti_status_bytes() -> None:
    erpm = _msg("ERPM_Duty_InputVoltage").encode(
        {"ERPM": -80000, "Duty": 12.5, "Input_Voltage": 532}
    )
    assert erpm == bytes([0xFF, 0xFE, 0xC7, 0x80, 0x00, 0x7D, 0x02, 0x14])
    cur = decode_signals(_msg("AC_DC_Current"), bytes([0x07, 0xD0, 0xFF, 0x38, 0, 0, 0, 0]))
    assert cur["AC_Current"] == pytest.approx(200.0)
    assert cur["DC_Current"] == pytest.approx(-20.0)
    temp_frame = bytes([0x01, 0x9A, 0x03, 0x20, 0x06, 0, 0, 0])
    temps = decode_signals(_msg("Temperatures_Fault"), temp_frame, decode_choices=False)
    assert temps == pytest.approx({"Controller_Temp": 41.0, "Motor_Temp": 80.0, "Fault_Code": 6})
    foc = decode_signals(_msg("Id_Iq"), bytes([0xFF, 0xFF, 0xD8, 0xF0, 0x00, 0x00, 0x4E, 0x20]))
    assert foc["Id"] == pytest.approx(-100.0)
    assert foc["Iq"] == pytest.approx(200.0)


def test_dti_io_status_bits() -> None:
    msg = _msg("IO_Status")
    # byte2 = 0b1000_0010: Digital_Input_2 and Digital_Output_4; byte3 drive enable;
    # byte4 bit1 DC current limit, bit7 motor temp limit; byte5 bit2 power limit; byte7 = 25.
    data = bytes([0x32, 0x00, 0x82, 0x01, 0x82, 0x04, 0x00, 0x19])
    dec = decode_signals(msg, data, decode_choices=False)
    assert dec["Throttle"] == 50
    assert dec["Digital_Input_2"] == 1 and dec["Digital_Input_1"] == 0
    assert dec["Digital_Output_4"] == 1 and dec["Digital_Output_1"] == 0
    assert dec["Drive_Enable"] == 1
    assert dec["DC_Current_Limit"] == 1 and dec["Capacitor_Temp_Limit"] == 0
    assert dec["Motor_Temp_Limit"] == 1 and dec["Power_Limit"] == 1
    assert dec["RPM_Max_Limit"] == 0
    assert dec["CAN_Map_Version"] == pytest.approx(2.5)
    assert msg.encode(dec) == data


def test_dti_command_bytes() -> None:
    assert _msg("SetMaxAcCurrent").encode({"Max_AC_Current": 282.8}) == bytes([0x0B, 0x0C])
    assert _msg("SetMaxAcBrakeCurrent").encode({"Max_AC_Brake_Current": -100.0}) == bytes(
        [0xFC, 0x18]
    )
    assert _msg("SetMaxDcCurrent").encode({"Max_DC_Current": 150.0}) == bytes([0x05, 0xDC])
    assert _msg("SetMaxDcBrakeCurrent").encode({"Max_DC_Brake_Current": -25.5}) == bytes(
        [0xFF, 0x01]
    )
    assert _msg("SetDriveEnable").encode({"Drive_Enable": 1}) == bytes([0x01, 0x00])


def test_powerctl_power_limits_bit_positions() -> None:
    msg = _msg("PowerLimits")
    zero = dict.fromkeys((s.name for s in msg.signals), 0)

    def enc(**values: float) -> bytes:
        return msg.encode({**zero, **values})

    assert enc(DischargeCurrentLimit=1023.5) == bytes([0xFF, 0x07, 0, 0, 0, 0, 0, 0])
    assert enc(ChargeCurrentLimit=1023.5) == bytes([0x00, 0xF8, 0x3F, 0, 0, 0, 0, 0])
    assert enc(DischargePowerLimit=511.75) == bytes([0, 0, 0xC0, 0xFF, 0x01, 0, 0, 0])
    assert enc(ChargePowerLimit=511.75) == bytes([0, 0, 0, 0, 0xFE, 0x0F, 0, 0])
    # ActiveConstraint 21 = 0b010101 at bits 44..49; Status FAULT (2) at bits 50..51.
    assert enc(ActiveConstraint=21) == bytes([0, 0, 0, 0, 0, 0x50, 0x01, 0])
    assert enc(Status=2) == bytes([0, 0, 0, 0, 0, 0, 0x08, 0])
    assert enc(Counter=15) == bytes([0, 0, 0, 0, 0, 0, 0xF0, 0])
    assert enc(Checksum=0xA5) == bytes([0, 0, 0, 0, 0, 0, 0, 0xA5])


@pytest.mark.parametrize("name", ["PowerLimits", "MotorLimits"])
def test_counter_and_checksum_placement(name: str) -> None:
    msg = _msg(name)
    crc = msg.get_signal_by_name("Checksum")
    counter = msg.get_signal_by_name("Counter")
    assert (crc.start, crc.length) == (56, 8)  # the whole of byte 7
    assert counter.length == 4 and counter.start + counter.length <= 56  # inside bytes 0..6
    assert msg.comment is not None and "0x1D" in msg.comment and "0xFF" in msg.comment


def test_power_limits_resolution_and_range() -> None:
    msg = _msg("PowerLimits")
    for name, need_max, max_step in (
        ("DischargeCurrentLimit", 1000.0, 0.5),
        ("ChargeCurrentLimit", 1000.0, 0.5),
        ("DischargePowerLimit", 400.0, 0.25),
        ("ChargePowerLimit", 400.0, 0.25),
    ):
        sig = msg.get_signal_by_name(name)
        top = ((1 << sig.length) - 1) * sig.scale + sig.offset
        assert sig.scale <= max_step
        assert top >= need_max and _range(sig)[1] >= need_max
        assert not sig.is_signed and _range(sig)[0] == 0


def test_full_power_limits_frame_with_crc_verifies() -> None:
    msg = _msg("PowerLimits")
    values = {
        "DischargeCurrentLimit": 412.5, "ChargeCurrentLimit": 37.0,
        "DischargePowerLimit": 80.0, "ChargePowerLimit": 20.25, "ActiveConstraint": 9,
        "Status": 1, "Counter": 7, "Checksum": 0,
    }
    body = msg.encode(values)[:7]
    frame = body + bytes([crc8_sae_j1850(body)])
    dec = decode_signals(msg, frame, decode_choices=False)
    assert dec["Checksum"] == crc8_sae_j1850(frame[:7])
    assert dec["Counter"] == 7 and dec["ActiveConstraint"] == 9
    corrupted = bytes([frame[0] ^ 0x01]) + frame[1:]
    assert crc8_sae_j1850(corrupted[:7]) != corrupted[7]


# ---------------------------------------------------------------- value tables


def test_active_constraint_value_tables() -> None:
    assert _choices("PowerLimits", "ActiveConstraint") == ACTIVE_CONSTRAINT
    assert _choices("MotorLimits", "MotorConstraintRL") == ACTIVE_CONSTRAINT
    assert _choices("MotorLimits", "MotorConstraintRR") == ACTIVE_CONSTRAINT
    sig = _msg("PowerLimits").get_signal_by_name("ActiveConstraint")
    assert max(ACTIVE_CONSTRAINT) <= _range(sig)[1]


def test_status_and_health_value_tables() -> None:
    want = {0: "OK", 1: "DEGRADED", 2: "FAULT"}
    assert _choices("PowerLimits", "Status") == want
    assert _choices("EstimatorState", "ModelHealth") == want


def test_dti_fault_code_table() -> None:
    table = _choices("Temperatures_Fault", "Fault_Code")
    assert sorted(table) == list(range(11))
    assert table[0] == "NO_FAULT"
    assert table[5] == "CONTROLLER_OVERTEMPERATURE"
    assert table[6] == "MOTOR_OVERTEMPERATURE"
    assert table[9] == "CAN_COMMAND_ERROR"


def test_dti_io_value_tables_fix_reference_defects() -> None:
    msg = _msg("IO_Status")
    for sig in msg.signals:
        if sig.length != 1:
            continue
        table = _choices("IO_Status", sig.name)
        if sig.name.startswith("Digital_"):
            assert table == {0: "disabled", 1: "enabled"}, sig.name
        else:
            assert table == {0: "inactive", 1: "active"}, sig.name
    assert _choices("IO_Status", "Drive_Enable") == {0: "disabled", 1: "enabled"}
    assert _choices("SetDriveEnable", "Drive_Enable") == {0: "not_allowed", 1: "allowed"}


# ---------------------------------------------------------------- round trips


def _raw_bounds(sig: Signal) -> tuple[int, int]:
    """Raw integer range allowed by both the bit width and the DBC physical range."""
    if sig.is_signed:
        lo, hi = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    else:
        lo, hi = 0, (1 << sig.length) - 1
    minimum, maximum = _range(sig)
    lo = max(lo, math.ceil((minimum - sig.offset) / sig.scale - 1e-9))
    hi = min(hi, math.floor((maximum - sig.offset) / sig.scale + 1e-9))
    assert lo <= hi, sig.name
    return lo, hi


def _mask(msg: Message) -> int:
    """Bit mask (frame read as a big-endian integer) of all bits that carry a signal."""
    ones = {s.name: (1 << s.length) - 1 if not s.is_signed else -1 for s in msg.signals}
    full = msg.encode(ones, scaling=False, strict=False)
    return int.from_bytes(full, "big")


@pytest.mark.parametrize("msg", ALL_MESSAGES, ids=lambda m: m.name)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_round_trip_physical(msg: Message, data: st.DataObject) -> None:
    values: dict[str, float] = {}
    for sig in msg.signals:
        lo, hi = _raw_bounds(sig)
        raw = data.draw(st.integers(lo, hi), label=sig.name)
        values[sig.name] = raw * sig.scale + sig.offset
    frame = msg.encode(values)
    assert len(frame) == msg.length
    decoded = decode_signals(msg, frame, decode_choices=False)
    for sig in msg.signals:
        assert decoded[sig.name] == pytest.approx(values[sig.name], abs=sig.scale * 1e-6), sig.name
    assert msg.encode(decoded) == frame


@pytest.mark.parametrize("msg", ALL_MESSAGES, ids=lambda m: m.name)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_round_trip_raw_payload(msg: Message, data: st.DataObject) -> None:
    payload = data.draw(st.binary(min_size=msg.length, max_size=msg.length))
    raw = decode_signals(msg, payload, scaling=False, decode_choices=False)
    again = msg.encode(raw, scaling=False, strict=False)
    mask = _mask(msg)
    assert int.from_bytes(again, "big") == int.from_bytes(payload, "big") & mask


def test_representative_values_round_trip() -> None:
    cases: dict[str, dict[str, float]] = {
        "BMS_PackState": {"Pack_Current": -150.5, "Pack_Inst_Voltage": 532.8, "Pack_SOC": 87.5,
                          "Relay_State": 0x61, "BMS_Checksum": 0x12},
        "VehicleSensors": {"CoolantTempRL": 35.2, "CoolantTempRR": -12.4, "AmbientTemp": 24.9,
                           "VehicleSpeed": 27.78},
        "EstimatorState": {"SocEstimate": 73.4, "SocSigma": 1.7, "OcvEstimate": 540.3,
                           "WindingTempRL": 85, "WindingTempRR": -10, "ThermalMarginRL": 35,
                           "ThermalMarginRR": -3, "ModelHealth": 1},
        "EnergyAdvisory": {"SustainablePower": 32.25, "RemainingEnergy": 5.43,
                           "RemainingRange": 18.7, "RemainingLaps": 12.5,
                           "EnergyPerDistance": 290.5},
        "MotorLimits": {"MotorCurrentLimitRL": 141.4, "MotorCurrentLimitRR": 0.0,
                        "MotorConstraintRL": 9, "MotorConstraintRR": 16, "Counter": 3,
                        "Checksum": 0},
    }
    for name, values in cases.items():
        msg = _msg(name)
        decoded = decode_signals(msg, msg.encode(values), decode_choices=False)
        for key, value in values.items():
            sig = msg.get_signal_by_name(key)
            assert decoded[key] == pytest.approx(value, abs=sig.scale / 2 + 1e-9), (name, key)


# ---------------------------------------------------------------- checksums


def _crc8_bitwise(data: bytes) -> int:
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_crc8_check_value() -> None:
    assert crc8_sae_j1850(b"123456789") == 0x4B


@pytest.mark.parametrize(
    ("hex_data", "crc"),
    [  # AUTOSAR SWS CRC Library, CRC8 (SAE-J1850) check table
        ("00000000", 0x59),
        ("F20183", 0x37),
        ("0FAA0055", 0x79),
        ("00FF5511", 0xB8),
        ("332255AABBCCDDEEFF", 0xCB),
        ("926B55", 0x8C),
        ("FFFFFFFF", 0x74),
    ],
)
def test_crc8_autosar_vectors(hex_data: str, crc: int) -> None:
    assert crc8_sae_j1850(bytes.fromhex(hex_data)) == crc


def test_crc8_empty_input() -> None:
    assert crc8_sae_j1850(b"") == 0x00  # init 0xFF xor xorout 0xFF


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=16))
def test_crc8_table_matches_bitwise_definition(data: bytes) -> None:
    assert crc8_sae_j1850(data) == _crc8_bitwise(data)


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=7, max_size=7), st.integers(0, 55))
def test_crc8_detects_every_single_bit_error(data: bytes, bit: int) -> None:
    flipped = bytearray(data)
    flipped[bit // 8] ^= 1 << (bit % 8)
    assert crc8_sae_j1850(bytes(flipped)) != crc8_sae_j1850(data)


def test_orion_checksum_hand_computed() -> None:
    # 0x6B1 + 8 = 0x6B9 -> 0xB9; bytes 0x64 + 0x0A + 0x1E + 0x14 = 0xA0; 0xB9 + 0xA0 = 0x159.
    frame = bytes([0x00, 0x64, 0x0A, 0x00, 0x1E, 0x14, 0x00, 0x59])
    assert orion_checksum(0x6B1, frame) == 0x59
    assert orion_checksum(0x6B0, frame) == 0x58
    assert orion_checksum(0x6B0, bytes([0xFF] * 7 + [0])) == (0x6B0 + 8 + 7 * 0xFF) & 0xFF


def test_orion_checksum_rejects_empty() -> None:
    with pytest.raises(ValueError):
        orion_checksum(0x6B0, b"")


# ---------------------------------------------------------------- docs/can.md stays in sync


def _doc_tables() -> dict[str, tuple[str, list[list[str]]]]:
    """``{message: (heading, rows)}`` of the signal tables in docs/can.md."""
    text = (DBC_DIR.parent / "docs" / "can.md").read_text(encoding="utf-8")
    tables: dict[str, tuple[str, list[list[str]]]] = {}
    current: str | None = None
    for line in text.splitlines():
        if line.startswith("#### `"):
            current = line.split("`")[1]
            tables[current] = (line, [])
        elif current is not None and line.startswith("| `"):
            tables[current][1].append([cell.strip() for cell in line.strip("|").split("|")])
        elif current is not None and not line.startswith("|") and line.strip():
            current = None
    return tables


def test_docs_tables_match_dbc() -> None:
    tables = _doc_tables()
    assert set(tables) == set(EXPECTED)
    for msg in ALL_MESSAGES:
        heading, rows = tables[msg.name]
        assert f"0x{msg.frame_id:X}" in heading or f"0x{msg.frame_id:04X}" in heading, heading
        assert f"DLC {msg.length}" in heading, heading
        assert {row[0].strip("`") for row in rows} == {s.name for s in msg.signals}, msg.name
        for row in rows:
            sig = msg.get_signal_by_name(row[0].strip("`"))
            lo, hi = _range(sig)
            order = "BE" if sig.byte_order == "big_endian" else "LE"
            kind = "signed" if sig.is_signed else "unsigned"
            doc_lo, doc_hi = (float(x) for x in row[9].split("…"))
            assert (int(row[1]), int(row[2]), row[3], row[4]) == (
                sig.start, sig.length, order, kind
            ), (msg.name, sig.name)
            assert float(row[6]) == pytest.approx(sig.scale), (msg.name, sig.name)
            assert float(row[7]) == pytest.approx(sig.offset), (msg.name, sig.name)
            assert row[8] == (sig.unit or "–"), (msg.name, sig.name)
            assert (doc_lo, doc_hi) == pytest.approx((lo, hi)), (msg.name, sig.name)


_ONE_MESSAGE_DBC = """VERSION ""

BU_: A

BO_ 514 {name}: 8 A
 SG_ {name}_Value : 0|16@1+ (1,0) [0|65535] "" A
"""


def test_cantools_overwrite_warning_becomes_one_note_naming_the_file(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import logging

    from controller.runtime.dbc import CANTOOLS_LOGGER, load_dbc_files

    first, second = tmp_path / "first.dbc", tmp_path / "second.dbc"
    first.write_text(_ONE_MESSAGE_DBC.format(name="Old"))
    second.write_text(_ONE_MESSAGE_DBC.format(name="New"))
    propagate = logging.getLogger(CANTOOLS_LOGGER).propagate
    db = load_dbc_files([first, second], strict=False)
    assert db.get_message_by_frame_id(0x202).name == "New"
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err.startswith(f"powerctl: note: {second}: Overwriting message 'Old' with 'New'")
    assert logging.getLogger(CANTOOLS_LOGGER).propagate == propagate
    load_dbc_files([first], strict=False)
    assert capsys.readouterr().err == ""
