"""Reason codes: which constraint binds a published limit (``ActiveConstraint`` in powerctl.dbc).

The numbers are part of the CAN interface; ``tests/test_reasons.py`` checks that the DBC value table
matches this enum exactly.
"""

from __future__ import annotations

from enum import IntEnum


class Reason(IntEnum):
    """Binding constraint of a limit."""

    NONE = 0
    HARDWARE_PACK = 1
    HARDWARE_MOTOR = 2
    VOLTAGE_MIN = 3
    VOLTAGE_MAX = 4
    SOC_MIN = 5
    SOC_MAX = 6
    CELL_CURRENT = 7
    CELL_TEMPERATURE = 8
    MOTOR_THERMAL = 9
    BMS_LIMIT = 10
    ENERGY = 11
    STALE_BMS_PACKSTATE = 12
    STALE_BMS_LIMITS = 13
    STALE_BMS_CELLVOLTAGES = 14
    STALE_INVERTER_RL = 15
    STALE_INVERTER_RR = 16
    STALE_VEHICLE_SENSORS = 17
    IMPLAUSIBLE_INPUT = 18
    VOLTAGE_NOT_VALID = 19
    CONTROLLER_FAULT = 20
    SHUTDOWN = 21
    TX_STALLED = 22


class Status(IntEnum):
    """``Status`` of ``PowerLimits``: OK, DEGRADED (limits reduced), FAULT (safe values)."""

    OK = 0
    DEGRADED = 1
    FAULT = 2


STALE_REASONS: frozenset[Reason] = frozenset(r for r in Reason if r.name.startswith("STALE_"))
