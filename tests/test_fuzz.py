"""Fuzzing with hypothesis: frame decoding, signal mapping, config parsing, log readers.

Garbage in never crashes, never gives a traceback-type error, and never raises a limit.
Example counts are reported by ``pytest --hypothesis-show-statistics``.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.config.loader import parse_settings
from controller.config.settings import Settings
from controller.errors import ConfigError, DataError
from sim_harness.replay.readers import read_log
from sim_harness.sil import SilRig
from tests.conftest import CONFIG_ET17

_MAPPED_IDS = [0x6B0, 0x6B1, 0x6B2, 0x2014, 0x2114, 0x2214, 0x2015, 0x2115, 0x2215, 0x310]


@pytest.fixture(scope="module")
def warm_rig(et17_settings: Settings) -> SilRig:
    rig = SilRig(et17_settings)
    rig.run(3.0)
    return rig


def _frame(arbitration_id: int, extended: bool, data: bytes) -> can.Message:
    """A frame; an identifier above 0x7FF is always extended."""
    return can.Message(arbitration_id=arbitration_id, data=data,
                       is_extended_id=extended or arbitration_id > 0x7FF)


frames = st.builds(
    _frame,
    st.one_of(st.sampled_from(_MAPPED_IDS), st.integers(0, 0x7FF)),
    st.booleans(),
    st.binary(min_size=0, max_size=8),
)


@settings(
    max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(garbage=st.lists(frames, min_size=1, max_size=30))
def test_garbage_frames_never_crash_or_raise_limits(
        warm_rig: SilRig, garbage: list[can.Message]) -> None:
    rig = warm_rig
    before = rig.tick()
    dis, chg = before.discharge_current_a, before.charge_current_a
    motors = list(before.motor_current_a)
    rig.extra_frames = garbage
    after = rig.tick()
    # A garbage frame that happens to decode to plausible values may change the estimate a
    # little; it can never lift a limit beyond the normal one-tick slew.
    step = rig.settings.limits.increase_rate_a_per_s * rig.period_s
    assert after.discharge_current_a <= dis + step + 1e-6
    assert after.charge_current_a <= chg + step + 1e-6
    for m0, m1 in zip(motors, after.motor_current_a, strict=True):
        assert m1 <= m0 + rig.settings.limits.motor_increase_rate_a_per_s * rig.period_s + 1e-6


def _mutations() -> st.SearchStrategy:
    keys = [
        "battery.n_series",
        "battery.capacity_ah",
        "loop.period_s",
        "limits.horizons_s",
        "inputs.pack_current_a.scale",
        "messages.BMS_Limits.timeout_s",
        "motor.units",
        "inverters",
        "dbc.files",
        "bus.bitrate",
        "limits.derating",
        "vehicle.name",
    ]
    values = st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(10**6), 10**6),
        st.floats(allow_nan=True),
        st.text(max_size=5),
        st.lists(st.integers(), max_size=3),
        st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    )
    return st.lists(st.tuples(st.sampled_from(keys), values), min_size=1, max_size=3)


@settings(max_examples=300, deadline=None)
@given(mutations=_mutations())
def test_config_mutations_give_config_error_or_valid_settings(
        mutations: list[tuple[str, object]]) -> None:
    data = tomllib.loads(CONFIG_ET17.read_text())
    for dotted, value in mutations:
        node = data
        parts = dotted.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict):
            if value is None:
                node.pop(parts[-1], None)
            else:
                node[parts[-1]] = value
    try:
        parse_settings(data, "fuzz.toml", str(CONFIG_ET17.parent))
    except ConfigError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("fuzz.toml")


@settings(max_examples=200, deadline=None)
@given(content=st.binary(max_size=400), suffix=st.sampled_from([".log", ".asc", ".trc", ".csv"]))
def test_log_readers_on_garbage(
    tmp_path_factory: pytest.TempPathFactory, content: bytes, suffix: str
) -> None:
    path: Path = tmp_path_factory.mktemp("fuzz") / f"x{suffix}"
    path.write_bytes(content)
    try:
        for msg in read_log(path):
            assert isinstance(msg, can.Message)
    except DataError as exc:
        assert "\n" not in str(exc)


@settings(max_examples=200, deadline=None)
@given(lines=st.lists(st.text(alphabet="0123456789ABCDEF#.() x-", max_size=30), max_size=10))
def test_candump_and_ms_trace_lines(
    tmp_path_factory: pytest.TempPathFactory, lines: list[str]
) -> None:
    for suffix in (".log", ".trc"):
        path: Path = tmp_path_factory.mktemp("fuzz") / f"y{suffix}"
        path.write_text("\n".join(lines))
        try:
            for msg in read_log(path):
                assert 0 <= msg.arbitration_id < 2**29
        except DataError:
            pass


@pytest.mark.parametrize(("name", "content", "where", "expected"), [
    ("bad.csv", b"a,b\nc,d\n", ":2: not a frame row (got 'c,d')", "python-can's CSV log"),
    ("bad.csv", b"timestamp,arbitration_id,extended,remote,error,dlc,data\n"
                b"1.0,0x100,0,0,0,2,AQI=\n1.1,zz,0,0\n", ":3: not a frame row", "CSV log"),
    ("bad.asc", b"date Thu Dec 24\n\xff\xfe garbage\n", ":2: not text", "Vector ASC text log"),
])
def test_junk_log_errors_name_file_line_and_the_format(tmp_path: Path, name: str, content: bytes,
                                                       where: str, expected: str) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(DataError) as err:
        list(read_log(path))
    message = str(err.value)
    assert message.startswith(f"{path}{where}"), message
    assert f"expected {expected}" in message or expected in message
    assert "unpack" not in message and "codec" not in message and "\n" not in message
