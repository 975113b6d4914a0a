"""Interoperability with DBC files and a CAN trace that other teams published.

The files live in ``<repo>/../shared/reference`` (never copied into the project). Each test
skips with a reason where that folder is absent. The tests pin down which reference
message/signal corresponds to ours, with its scaling, byte order and signedness, as
documented in docs/can.md ("Reference files: corresponding signals"), and show that frames
laid out by the reference decode to the same physical values with our files.
"""

from __future__ import annotations

import functools
import statistics
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cantools
import pytest
from cantools.database.can import Database, Message
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.can_crc import orion_checksum
from tests.can_helpers import decode_signals, load_dbc

REPO = Path(__file__).resolve().parents[1]
REFERENCE = REPO.parent / "shared" / "reference"
ORION_FSLART = REFERENCE / "dbc/orion_bms2_dbc/fslart_t26/Orion_CANBUS_22_07_2025.dbc"
ORION_OSCHAR = REFERENCE / "dbc/orion_bms2_dbc/oschar157_cangauge/Orion_CANBUS.dbc"
DTI_V25_SID = REFERENCE / "dbc/dti_hv500_dbc/fslart_t26/hv500_can2_map_v25_SID.dbc"
DTI_V24_EID = REFERENCE / "dbc/dti_hv500_dbc/ugent_autonomous2023/hv500_can2_map_v24_EID_left.dbc"
DTI_V24_CUSTOM = REFERENCE / "dbc/dti_hv500_dbc/amrlxyz_bms_gui/hv500_can2_map_v24_EID_custom.dbc"
ALIGN = REFERENCE / "can-logs/align-ar23"


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"reference file {path} is absent (../shared/reference not available)")
    return path


@functools.cache
def _load_cached(path: Path, strict: bool) -> Database:
    return load_dbc(path, strict)


def _load(path: Path, strict: bool = True) -> Database:
    return _load_cached(_need(path), strict)


@functools.cache
def _ours(name: str) -> Database:
    return load_dbc(REPO / "dbc" / f"{name}.dbc")


def _decode(msg: Message, data: bytes, **kwargs: Any) -> dict[str, Any]:
    return decode_signals(msg, data, decode_choices=False, **kwargs)


def _layout(msg: Message, signal: str) -> tuple[int, int, str, bool, float, float]:
    sig = msg.get_signal_by_name(signal)
    return (sig.start, sig.length, sig.byte_order, sig.is_signed, sig.scale, sig.offset)


def _trace_frames(path: Path) -> Iterator[tuple[int, bytes]]:
    """Frames of the Align trace files: lines ``t ID#HEX`` or ``(t) ID#HEX``."""
    with path.open() as handle:
        for line in handle:
            parts = line.split()
            if len(parts) < 2 or "#" not in parts[1]:
                continue
            ident, data = parts[1].split("#", 1)
            yield int(ident, 16), bytes.fromhex(data)


# ---------------------------------------------------------------- Orion, FSLART T26 (custom set)

# our signal -> (their message, their signal, their layout) in Orion_CANBUS_22_07_2025.dbc
FSLART_ORION = {
    "Pack_Current": ("MSGID_0X80", "Pack_Current", (40, 16, "little_endian", False, 0.1, 0.0)),
    "Pack_Inst_Voltage": (
        "MSGID_0X80", "Pack_Inst_Voltage", (0, 16, "little_endian", False, 0.01, 0.0)
    ),
    "Pack_SOC": ("MSGID_0X80", "Pack_SOC", (39, 8, "big_endian", False, 1.0, 0.0)),
    "Pack_DCL": ("MSGID_0X84", "Pack_DCL", (39, 8, "big_endian", False, 1.0, 0.0)),
    "Pack_CCL": ("MSGID_0X84", "Pack_CCL", (47, 8, "big_endian", False, 1.0, 0.0)),
    "High_Temperature": ("MSGID_0X82", "High_Temperature", (7, 8, "big_endian", False, 1.0, 0.0)),
    "Low_Temperature": ("MSGID_0X82", "Low_Temperature", (23, 8, "big_endian", False, 1.0, 0.0)),
    "Low_Cell_Voltage": (
        "MSGID_0X81", "Low_Cell_Voltage", (24, 16, "little_endian", False, 0.0001, 0.0)
    ),
    "High_Cell_Voltage": (
        "MSGID_0X81", "High_Cell_Voltage", (0, 16, "little_endian", False, 0.0001, 0.0)
    ),
}


def test_fslart_orion_loads_only_non_strict() -> None:
    with pytest.raises(cantools.database.UnsupportedDatabaseFormatError, match="overlapping"):
        cantools.database.load_file(str(_need(ORION_FSLART)), strict=True)
    db = _load(ORION_FSLART, strict=False)
    assert {hex(m.frame_id) for m in db.messages} >= {"0x80", "0x81", "0x82", "0x84"}


@pytest.mark.parametrize("ours", sorted(FSLART_ORION))
def test_fslart_orion_signal_correspondence(ours: str) -> None:
    db = _load(ORION_FSLART, strict=False)
    message, signal, layout = FSLART_ORION[ours]
    got = _layout(db.get_message_by_name(message), signal)
    assert got[:4] == layout[:4]
    assert got[4:] == pytest.approx(layout[4:])  # their export writes 0.010000000000000002


def test_fslart_orion_pack_current_is_unsigned_so_charge_wraps() -> None:
    """Orion sends a signed int16; the FSLART file declares it unsigned.

    A charge current of -5.0 A (raw 0xFFCE) therefore decodes there as +6548.6 A: the mapping
    must reinterpret raw >= 0x8000 as negative (value - 6553.6 A) or the frame is implausible.
    """
    msg = _load(ORION_FSLART, strict=False).get_message_by_name("MSGID_0X80")
    frame = bytearray(8)
    frame[5:7] = (-50 & 0xFFFF).to_bytes(2, "little")  # Pack_Current at bits 40..55, LE
    decoded = _decode(msg, bytes(frame))
    assert decoded["Pack_Current"] == pytest.approx(6548.6)
    assert decoded["Pack_Current"] - 6553.6 == pytest.approx(-5.0)


def test_fslart_orion_mapped_to_si() -> None:
    """Physical values written through the FSLART layout come back in SI with the mapping."""
    db = _load(ORION_FSLART, strict=False)
    m80 = db.get_message_by_name("MSGID_0X80")
    values = {"Pack_Inst_Voltage": 532.8, "Pack_Open_Voltage": 540.0, "Pack_SOC": 87,
              "Pack_Current": 123.4, "Blank": 1720}
    dec = _decode(m80, m80.encode(values, strict=False))
    assert dec["Pack_Inst_Voltage"] == pytest.approx(532.8)  # V, scale 0.01
    assert dec["Pack_SOC"] * 0.01 == pytest.approx(0.87)  # 1 % steps -> fraction
    assert dec["Pack_Current"] == pytest.approx(123.4)  # discharge positive
    m81 = db.get_message_by_name("MSGID_0X81")
    cells = {"High_Cell_Voltage": 4.1234, "High_Cell_Voltage_ID": 7, "Low_Cell_Voltage": 3.3456,
             "Low_Cell_Voltage_ID": 99, "Avg_Cell_Voltage": 3.7}
    dec = _decode(m81, m81.encode(cells, strict=False))
    assert dec["Low_Cell_Voltage"] == pytest.approx(3.3456)
    assert dec["High_Cell_Voltage"] == pytest.approx(4.1234)


# ---------------------------------------------------------------- Orion default-style exports

ORION_DEFAULT_SAME = {
    "BMS_PackState": ("MSGID_0X6B0", {"Pack_Inst_Voltage": "Pack_Inst_Voltage",
                                      "Pack_SOC": "Pack_SOC", "Relay_State": "Relay_State"}),
    "BMS_Limits": ("MSGID_0X6B1", {"Pack_DCL": "Pack_DCL", "Pack_CCL": "Pack_CCL"}),
}


@pytest.mark.parametrize(
    "path", [ORION_OSCHAR, ALIGN / "Orion_CANBUS.dbc"], ids=["oschar", "align"]
)
@settings(max_examples=100, deadline=None)
@given(payload=st.binary(min_size=8, max_size=8))
def test_orion_default_layout_matches_ours(path: Path, payload: bytes) -> None:
    theirs = _load(path)
    ours = _ours("orion_bms2")
    for our_name, (their_name, pairs) in ORION_DEFAULT_SAME.items():
        a = _decode(ours.get_message_by_name(our_name), payload)
        b = _decode(theirs.get_message_by_name(their_name), payload)
        for our_sig, their_sig in pairs.items():
            assert a[our_sig] == pytest.approx(b[their_sig]), (our_name, our_sig)
    a = _decode(ours.get_message_by_name("BMS_PackState"), payload)
    b = _decode(theirs.get_message_by_name("MSGID_0X6B0"), payload)
    # They export Pack_Current unsigned: equal below 0x8000, 6553.6 A apart above.
    wrapped = payload[0] >= 0x80
    assert b["Pack_Current"] - a["Pack_Current"] == pytest.approx(6553.6 if wrapped else 0.0)
    a = _decode(ours.get_message_by_name("BMS_Limits"), payload)
    b = _decode(theirs.get_message_by_name("MSGID_0X6B1"), payload)
    for sig, byte in (("High_Temperature", payload[4]), ("Low_Temperature", payload[5])):
        assert b[sig] - a[sig] == (256 if byte >= 0x80 else 0)  # theirs unsigned, ours signed


# ---------------------------------------------------------------- Align AR23 trace


def test_align_orion_checksum_and_values() -> None:
    theirs = _load(ALIGN / "Orion_CANBUS.dbc")
    ours = _ours("orion_bms2")
    checked = 0
    voltages = []
    for name in ("data.trc", "formatted_data.trc"):
        for frame_id, data in _trace_frames(_need(ALIGN / name)):
            if frame_id not in (0x6B0, 0x6B1):
                continue
            assert data[7] == orion_checksum(frame_id, data)
            mine = _decode(ours.get_message_by_frame_id(frame_id), data)
            ref = _decode(theirs.get_message_by_frame_id(frame_id), data)
            assert mine["BMS_Checksum"] == data[7]
            if frame_id == 0x6B0:
                voltages.append(mine["Pack_Inst_Voltage"])
                assert mine["Pack_Inst_Voltage"] == pytest.approx(ref["Pack_Inst_Voltage"])
                assert mine["Pack_SOC"] == pytest.approx(ref["Pack_SOC"])
            else:
                assert mine["Pack_DCL"] == ref["Pack_DCL"]
                assert mine["High_Temperature"] == ref["High_Temperature"]
            checked += 1
    assert checked > 1000
    assert 280.0 < min(voltages) <= max(voltages) < 310.0


def test_align_cascadia_signals_and_dc_current_sign() -> None:
    db = _load(ALIGN / "cascadia.dbc")
    expect = {
        ("M166_Current_Info", "D4_DC_Bus_Current"): (48, 16, "little_endian", True, 0.1, 0.0),
        ("M167_Voltage_Info", "D1_DC_Bus_Voltage"): (0, 16, "little_endian", True, 0.1, 0.0),
        ("M165_Motor_Position_Info", "D2_Motor_Speed"): (16, 16, "little_endian", True, 1.0, 0.0),
        ("M162_Temperature_Set_3", "D3_Motor_Temperature"): (
            32, 16, "little_endian", True, 0.1, 0.0,
        ),
        ("M168_Flux_ID_IQ_Info", "D4_Iq"): (48, 16, "little_endian", True, 0.1, 0.0),
        ("BMS_Current_Limit", "D1_Max_Discharge_Current"): (
            0, 16, "little_endian", False, 1.0, 0.0,
        ),
    }
    for (message, signal), layout in expect.items():
        assert _layout(db.get_message_by_name(message), signal) == layout
    current = db.get_message_by_name("M166_Current_Info")
    torque = db.get_message_by_name("M172_Torque_And_Timer_Info")
    last_torque = 0.0
    motoring = []
    for frame_id, data in _trace_frames(_need(ALIGN / "formatted_data.trc")):
        if frame_id == torque.frame_id:
            last_torque = _decode(torque, data)["D2_Torque_Feedback"]
        elif frame_id == current.frame_id and last_torque > 20.0:
            motoring.append(_decode(current, data)["D4_DC_Bus_Current"])
    assert len(motoring) > 100
    assert statistics.mean(motoring) > 5.0  # DC bus current is positive while motoring


# ---------------------------------------------------------------- DTI HV-500 maps

# our signal -> reference signal, per our message name (same bytes, same scaling)
DTI_SIGNALS = {
    "ERPM_Duty_InputVoltage": ("HV500_ERPM_DUTY_VOLTAGE", {
        "ERPM": "Actual_ERPM", "Duty": "Actual_Duty", "Input_Voltage": "Actual_InputVoltage"}),
    "AC_DC_Current": ("HV500_AC_DC_current", {
        "AC_Current": "Actual_ACCurrent", "DC_Current": "Actual_DCCurrent"}),
    "Temperatures_Fault": ("HV500_Temperatures", {
        "Controller_Temp": "Actual_TempController", "Motor_Temp": "Actual_TempMotor",
        "Fault_Code": "Actual_FaultCode"}),
    "Id_Iq": ("HV500_FOC", {"Id": "Actual_FOC_id", "Iq": "Actual_FOC_iq"}),
    "IO_Status": ("HV500_MISC", {
        "Throttle": "Actual_Throttle", "Brake": "Actual_Brake",
        **{f"Digital_Input_{i}": f"Digital_input_{i}" for i in range(1, 5)},
        **{f"Digital_Output_{i}": f"Digital_output_{i}" for i in range(1, 5)},
        "Drive_Enable": "Drive_enable", "Capacitor_Temp_Limit": "Capacitor_temp_limit",
        "DC_Current_Limit": "DC_current_limit", "Drive_Enable_Limit": "Drive_enable_limit",
        "IGBT_Accel_Temp_Limit": "IGBT_accel_limit", "IGBT_Temp_Limit": "IGBT_temp_limit",
        "Input_Voltage_Limit": "Input_voltage_limit", "Motor_Accel_Temp_Limit": "Motor_accel_limit",
        "Motor_Temp_Limit": "Motor_temp_limit", "RPM_Min_Limit": "RPM_min_limit",
        "RPM_Max_Limit": "RPM_max_limit", "Power_Limit": "Power_limit",
        "CAN_Map_Version": "CAN_map_version"}),
    "SetMaxAcCurrent": ("HV500_SetMaxAcCurrent", {"Max_AC_Current": "CMD_MaxAcCurrent"}),
    "SetMaxAcBrakeCurrent": (
        "HV500_SetMaxAcBrakeCurrent", {"Max_AC_Brake_Current": "CMD_MaxAcBrakeCurrent"}),
    "SetMaxDcCurrent": ("HV500_SetMaxDcCurrent", {"Max_DC_Current": "CMD_MaxDcCurrent"}),
    "SetMaxDcBrakeCurrent": (
        "HV500_SetMaxDcBrakeCurrent", {"Max_DC_Brake_Current": "CMD_MaxDcBrakeCurrent"}),
    "SetDriveEnable": ("HV500_SetDriveEnable", {"Drive_Enable": "CMD_DriveEnable"}),
}


def _dti_pairs(reference: Database, node: int, shift: int) -> Iterator[tuple[Message, Message]]:
    ours = _ours("dti_hv500")
    for name, (their_name, _) in DTI_SIGNALS.items():
        mine = ours.get_message_by_name(name)
        packet = mine.frame_id >> 8
        theirs = reference.get_message_by_name(their_name)
        assert theirs.frame_id == (packet << shift) | node, name
        assert theirs.length == mine.length, name
        yield mine, theirs


def test_dti_v25_sid_ids_follow_packet_scheme() -> None:
    db = _load(DTI_V25_SID)
    pairs = list(_dti_pairs(db, node=4, shift=5))
    assert all(not theirs.is_extended_frame for _, theirs in pairs)
    assert len(pairs) == len(DTI_SIGNALS)


def test_dti_v24_eid_ids_follow_packet_scheme() -> None:
    db = _load(DTI_V24_EID)
    pairs = list(_dti_pairs(db, node=1, shift=8))
    assert all(theirs.is_extended_frame for _, theirs in pairs)


@pytest.mark.parametrize("path", [DTI_V25_SID, DTI_V24_EID], ids=["v25_sid", "v24_eid"])
@settings(max_examples=100, deadline=None)
@given(payload=st.binary(min_size=8, max_size=8))
def test_dti_reference_payloads_decode_identically(path: Path, payload: bytes) -> None:
    reference = _load(path)
    ours = _ours("dti_hv500")
    for name, (their_name, signals) in DTI_SIGNALS.items():
        mine = ours.get_message_by_name(name)
        theirs = reference.get_message_by_name(their_name)
        data = payload[: mine.length]
        a = _decode(mine, data)
        b = _decode(theirs, data)
        for our_sig, their_sig in signals.items():
            assert a[our_sig] == pytest.approx(b[their_sig]), (name, our_sig)


def test_dti_reference_value_table_defects_are_fixed_here() -> None:
    v25 = _load(DTI_V25_SID).get_message_by_name("HV500_MISC")
    v24 = _load(DTI_V24_EID).get_message_by_name("HV500_MISC")
    ours = _ours("dti_hv500").get_message_by_name("IO_Status")

    def table(msg: Message, signal: str) -> dict[int, str]:
        choices = msg.get_signal_by_name(signal).choices
        assert choices is not None
        return {int(k): str(v) for k, v in choices.items()}

    for ref in (v25, v24):
        assert "enabled" in table(ref, "Digital_input_2")[0]  # defect: 0 labelled "enabled"
        assert table(ref, "IGBT_accel_limit")[1].endswith("inactive")  # defect: 1 "inactive"
    assert table(v24, "DC_current_limit")[0].endswith("_active")  # defect in v2.4
    assert table(v25, "DC_current_limit")[0].endswith("inactive")  # fixed in v2.5
    assert table(ours, "Digital_Input_2") == {0: "disabled", 1: "enabled"}
    assert table(ours, "DC_Current_Limit") == {0: "inactive", 1: "active"}
    assert table(ours, "IGBT_Accel_Temp_Limit") == {0: "inactive", 1: "active"}


def test_dti_brake_limit_sign_differs_between_reference_maps() -> None:
    """v2.5 gives the max brake currents as negative ranges, v2.4 as positive; we follow v2.5."""
    v25 = _load(DTI_V25_SID)
    v24 = _load(DTI_V24_EID)
    ours = _ours("dti_hv500")
    for ref_msg, ref_sig, our_msg, our_sig in (
        ("HV500_SetMaxAcBrakeCurrent", "CMD_MaxAcBrakeCurrent", "SetMaxAcBrakeCurrent",
         "Max_AC_Brake_Current"),
        ("HV500_SetMaxDcBrakeCurrent", "CMD_MaxDcBrakeCurrent", "SetMaxDcBrakeCurrent",
         "Max_DC_Brake_Current"),
    ):
        s25 = v25.get_message_by_name(ref_msg).get_signal_by_name(ref_sig)
        s24 = v24.get_message_by_name(ref_msg).get_signal_by_name(ref_sig)
        mine = ours.get_message_by_name(our_msg).get_signal_by_name(our_sig)
        assert s25.maximum == 0 and s25.minimum is not None and s25.minimum < 0
        assert s24.minimum == 0 and s24.maximum is not None and s24.maximum > 0
        assert (mine.minimum, mine.maximum) == (s25.minimum, s25.maximum)


def test_dti_custom_v24_map_does_not_load() -> None:
    with pytest.raises(cantools.database.UnsupportedDatabaseFormatError, match="VAL_"):
        cantools.database.load_file(str(_need(DTI_V24_CUSTOM)), strict=False)
