"""The signal-mapping layer works on DBCs we did not write, through config alone.

FSLART T26's Orion export (loads only with strict=False, Pack_Current exported unsigned) and the
v2.5 standard-ID DTI HV-500 map (node 4 built into the IDs) replace our BMS and inverter DBCs; only
the config's [dbc], [messages] and [inputs] tables change.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from controller.config.loader import load_settings
from controller.limits.reasons import Status
from controller.runtime.controller import Controller
from controller.runtime.dbc import load_settings_dbc
from tests.can_helpers import load_dbc
from tests.conftest import CONFIG_ET17, REPO


def _config(reference: Path, tmp_path: Path) -> Path:
    orion = reference / "dbc/orion_bms2_dbc/fslart_t26/Orion_CANBUS_22_07_2025.dbc"
    dti = reference / "dbc/dti_hv500_dbc/fslart_t26/hv500_can2_map_v25_SID.dbc"
    base = CONFIG_ET17.read_text()
    head = base[: base.index("[dbc]")]
    tail = base[base.index("[battery]") :].replace(
        'cell_params = "cells/', 'cell_params = "' + str(REPO / "config" / "cells") + "/"
    )
    tail = tail.replace(
        'thermal_params = "motors/', 'thermal_params = "' + str(REPO / "config" / "motors") + "/"
    )
    text = (
        head
        + f"""
[dbc]
files = ["{orion}", "{dti}", "{REPO / "dbc" / "powerctl.dbc"}", "{REPO / "dbc" / "dti_hv500.dbc"}"]
strict = false

[[inverters]]
name = "RL"
node_id = 0   # the v2.5 standard-ID map has node 4 built into its IDs

[[inverters]]
name = "RR"
node_id = 0x14

[messages.MSGID_0X80]
timeout_s = 0.1
stale_reason = "STALE_BMS_PACKSTATE"

[messages.MSGID_0X84]
timeout_s = 0.5
stale_reason = "STALE_BMS_LIMITS"

[messages.MSGID_0X81]
timeout_s = 0.5
stale_reason = "STALE_BMS_CELLVOLTAGES"

[messages.HV500_ERPM_DUTY_VOLTAGE]
timeout_s = 0.1
stale_reason = "STALE_INVERTER_RL"

[messages.HV500_AC_DC_current]
timeout_s = 0.1
stale_reason = "STALE_INVERTER_RL"

[inputs.pack_current_a]
message = "MSGID_0X80"
signal = "Pack_Current"
signed_bits = 16        # exported unsigned; Orion sends signed int16 (discharge +)
min = -1000.0
max = 1000.0

[inputs.pack_voltage_v]
message = "MSGID_0X80"
signal = "Pack_Inst_Voltage"
min = 0.0
max = 700.0

[inputs.bms_soc_fraction]
message = "MSGID_0X80"
signal = "Pack_SOC"
scale = 0.01            # 1 % resolution in this export

[inputs.bms_discharge_limit_a]
message = "MSGID_0X84"
signal = "Pack_DCL"

[inputs.cell_voltage_min_v]
message = "MSGID_0X81"
signal = "Low_Cell_Voltage"
min = 0.5
max = 5.0

[inputs.motor_speed_rpm_rl]
message = "HV500_ERPM_DUTY_VOLTAGE"
signal = "Actual_ERPM"
scale = 0.1

[inputs.phase_current_peak_a_rl]
message = "HV500_AC_DC_current"
signal = "Actual_ACCurrent"

"""
        + tail
    )
    # This car maps one inverter only: drop the second motor unit.
    text = text.replace('[[motor.units]]\nname = "RR"\ninverter = "RR"\n', "")
    path = tmp_path / "fslart.toml"
    path.write_text(text)
    return path


def test_foreign_dbcs_map_through_config_alone(reference_dir: Path, tmp_path: Path) -> None:
    settings = load_settings(_config(reference_dir, tmp_path))
    db = load_settings_dbc(settings)
    controller = Controller(settings, db)
    ref_orion = load_dbc(
        reference_dir / "dbc/orion_bms2_dbc/fslart_t26/Orion_CANBUS_22_07_2025.dbc", strict=False
    )
    ref_dti = load_dbc(reference_dir / "dbc/dti_hv500_dbc/fslart_t26/hv500_can2_map_v25_SID.dbc")
    m80 = ref_orion.get_message_by_name("MSGID_0X80")
    # A charging frame: -12.3 A as Orion sends it (int16), i.e. raw 0xFF85 in the unsigned export.
    raw = bytearray(8)
    raw[0:2] = int(560.25 / 0.01 + 0.5).to_bytes(2, "little")
    raw[4] = 80
    raw[5:7] = (-123 & 0xFFFF).to_bytes(2, "little")
    erpm = ref_dti.get_message_by_name("HV500_ERPM_DUTY_VOLTAGE")
    acdc = ref_dti.get_message_by_name("HV500_AC_DC_current")
    import can

    controller.receive(
        can.Message(arbitration_id=m80.frame_id, data=bytes(raw), is_extended_id=False), 0.0
    )
    controller.receive(
        can.Message(
            arbitration_id=erpm.frame_id,
            is_extended_id=False,
            data=erpm.encode({"Actual_ERPM": 40000, "Actual_Duty": 0, "Actual_InputVoltage": 560}),
        ),
        0.0,
    )
    controller.receive(
        can.Message(
            arbitration_id=acdc.frame_id,
            is_extended_id=False,
            data=acdc.encode({"Actual_ACCurrent": 123.4, "Actual_DCCurrent": 10.0}),
        ),
        0.0,
    )
    snap = controller.snapshot
    assert snap.value("pack_current_a") == pytest.approx(-12.3)
    assert snap.value("pack_voltage_v") == pytest.approx(560.25)
    assert snap.value("bms_soc_fraction") == pytest.approx(0.80)
    assert snap.value("motor_speed_rpm_rl") == pytest.approx(4000.0)
    assert snap.value("phase_current_peak_a_rl") == pytest.approx(123.4)
    assert controller.signal_map.counters.decoded == 3
    # Unmapped messages of the foreign DBC are not decoded.
    temps = ref_dti.get_message_by_name("HV500_Temperatures")
    controller.receive(
        can.Message(arbitration_id=temps.frame_id, is_extended_id=False, data=bytes(8)), 0.0
    )
    assert controller.signal_map.counters.unknown_id == 1
    out_frames = controller.step(0.0)
    assert out_frames  # it publishes (FAULT until the slower messages arrive)
    assert controller.last_output is not None
    assert controller.last_output.status is Status.FAULT
