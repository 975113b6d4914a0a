"""The typed settings of one vehicle configuration file (all SI units, names carry the unit).

Every section is a frozen dataclass; :func:`controller.config.typed.build` fills it from TOML and
rejects unknown keys, missing keys, wrong types and out-of-range values with one line.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from controller.config.typed import bounds

#: Model inputs the controller understands; a mapping names a DBC message and signal for each.
#: Per-motor inputs end in ``_<inverter name lower-case>`` (e.g. ``motor_speed_rpm_rl``).
PACK_INPUTS: tuple[str, ...] = (
    "pack_current_a",
    "pack_voltage_v",
    "bms_soc_fraction",
    "bms_discharge_limit_a",
    "bms_charge_limit_a",
    "cell_temp_max_c",
    "cell_temp_min_c",
    "cell_voltage_min_v",
    "cell_voltage_max_v",
    "ambient_temp_c",
    "vehicle_speed_mps",
)
MOTOR_INPUT_STEMS: tuple[str, ...] = (
    "motor_speed_rpm",
    "phase_current_peak_a",
    "phase_current_rms_a",
    "dc_current_a",
    "dc_link_voltage_v",
    "motor_temp_c",
    "inverter_temp_c",
    "coolant_temp_c",
)


@dataclass(frozen=True)
class VehicleSettings:
    """Identity of the vehicle this file configures."""

    name: str
    description: str = ""


@dataclass(frozen=True)
class LoopSettings:
    """Fixed-step loop timing and real-time options (each guarded: warn and go on if refused)."""

    period_s: float = field(default=0.01, metadata=bounds(0.001, 1.0))
    estimator_period_s: float = field(default=0.1, metadata=bounds(0.001, 10.0))
    sched_fifo_priority: int = field(default=0, metadata=bounds(0, 99))
    lock_memory: bool = False
    cpu_affinity: tuple[int, ...] = field(default=(), metadata=bounds(0, 1023))


@dataclass(frozen=True)
class BusSettings:
    """The CAN bus, opened with ``can.Bus(interface, channel, ignore_config=True, **options)``."""

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = field(default=1_000_000, metadata=bounds(10_000, 8_000_000))
    reopen_delay_s: float = field(default=0.5, metadata=bounds(0.0, 60.0))
    max_frames_per_tick: int = field(default=256, metadata=bounds(1, 100_000))
    #: Sends refused for a full transmit queue this long (no send through) degrade the limits.
    stall_after_s: float = field(default=0.1, metadata=bounds(0.01, 10.0))
    #: Extra keyword arguments for the python-can interface, e.g. for ``zenoh``:
    #: ``options = { port = "17447", router = "tcp/192.0.2.1:7447" }`` (strings; the interface
    #: parses them).
    options: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class DbcSettings:
    """DBC files (paths relative to the config file) and whether cantools loads them strictly."""

    files: tuple[str, ...]
    strict: bool = True


@dataclass(frozen=True)
class InverterSettings:
    """One inverter: its name (suffix of its per-motor inputs) and CAN node ID."""

    name: str
    node_id: int = field(metadata=bounds(0, 0xFF))
    #: Command protocol for the limits sent to this inverter: "dti" (DTI HV-500 SetMax* frames)
    #: or "none" (the inverter is only listened to).
    protocol: str = field(default="dti", metadata=bounds(choices=("dti", "none")))
    #: Command frames are sent when their value changes and at least this often [s].
    command_refresh_s: float = field(default=0.1, metadata=bounds(0.0, 10.0))


@dataclass(frozen=True)
class MessageSettings:
    """Receive-side settings of one mapped message: staleness timeout and the reason it raises."""

    timeout_s: float = field(metadata=bounds(0.0, 60.0, min_exclusive=True))
    stale_reason: str
    #: DBC message name; empty means the table key is the DBC name.
    dbc_message: str = ""
    #: Inverter whose node ID is ORed into the DBC frame ID ("" for none).
    inverter: str = ""
    #: Frame checksum to verify before decoding: "" (none) or "orion" (Orion BMS 2 byte 7).
    checksum: str = field(default="", metadata=bounds(choices=("", "orion")))
    #: Rolling-counter signal of the message ("" for none): a repeated value (a stuck sender)
    #: rejects the frame, a jump (lost frames) is counted.
    counter_signal: str = ""


@dataclass(frozen=True)
class InputMapping:
    """One model input: DBC message and signal, then ``si = sign * (value * scale + offset)``.

    ``min``/``max`` bound the plausible SI value; outside them the sample is counted and ignored.
    """

    message: str
    signal: str
    scale: float = 1.0
    offset: float = 0.0
    sign: float = field(default=1.0, metadata=bounds(-1.0, 1.0))
    min: float = -1e9
    max: float = 1e9
    #: Reinterpret the raw value as a two's-complement integer of this width (0 = as the DBC
    #: says): for exports that declare a signed quantity unsigned, e.g. Orion Pack_Current.
    signed_bits: int = field(default=0, metadata=bounds(0, 64))
    #: A second signal of the same message: the input is the magnitude √(a² + b²) of the two
    #: (e.g. a phase-current amplitude from Id and Iq); scale/offset/sign apply to the result.
    quadrature_signal: str = ""


@dataclass(frozen=True)
class BatterySettings:
    """The pack: cell parameter file, topology and operating bounds."""

    cell_params: str
    n_series: int = field(metadata=bounds(1, 1000))
    n_parallel: int = field(metadata=bounds(1, 1000))
    pack_voltage_min_v: float = field(metadata=bounds(0.0, 2000.0, min_exclusive=True))
    pack_voltage_nominal_v: float = field(metadata=bounds(0.0, 2000.0, min_exclusive=True))
    pack_voltage_max_v: float = field(metadata=bounds(0.0, 2000.0, min_exclusive=True))
    capacity_ah: float = field(metadata=bounds(0.0, 10_000.0, min_exclusive=True))
    energy_kwh: float = field(metadata=bounds(0.0, 1000.0, min_exclusive=True))
    soc_min_fraction: float = field(default=0.10, metadata=bounds(0.0, 1.0))
    soc_max_fraction: float = field(default=1.0, metadata=bounds(0.0, 1.0))
    #: A pack voltage below this is "voltage not valid" (DC link de-energised), never a 0 V pack.
    voltage_valid_min_v: float = field(default=50.0, metadata=bounds(0.0, 2000.0))
    initial_soc_fraction: float = field(default=-1.0, metadata=bounds(-1.0, 1.0))


@dataclass(frozen=True)
class EkfSettingsToml:
    """Noise settings of the SoC EKF (cell level)."""

    soc_process_noise: float = field(default=1e-7, metadata=bounds(0.0, 1.0))
    rc_process_noise_v: float = field(default=1e-4, metadata=bounds(0.0, 1.0))
    voltage_noise_v: float = field(default=0.01, metadata=bounds(0.0, 10.0, min_exclusive=True))
    initial_soc_sigma: float = field(default=0.1, metadata=bounds(0.0, 1.0, min_exclusive=True))
    initial_rc_sigma_v: float = field(default=0.01, metadata=bounds(0.0, 1.0))
    #: RC branches with τ ≥ this everywhere run open loop (no Kalman gain) [s]
    slow_branch_tau_s: float = field(default=1000.0, metadata=bounds(0.0, 1e9, min_exclusive=True))
    #: factor c on the cell file's model-error term in R: R = σ_v² + (c·σ_model(soc, T))²
    #: (0: off; needs the cell file's voltage_margin)
    model_error_noise_scale: float = field(default=0.0, metadata=bounds(0.0, 1e3))
    #: correlation time τ_b of the model-error bias state [s]: the state is augmented with a
    #: Gauss–Markov voltage bias of σ_b = the cell file's model error (0: off; needs the cell
    #: file's voltage_margin)
    model_error_bias_tau_s: float = field(default=0.0, metadata=bounds(0.0, 1e6))
    #: σ of the open-loop (slow) branches' voltage at a (re)start [V], carried as a consider
    #: state (0: the branch is known to start at 0 V)
    initial_slow_sigma_v: float = field(default=0.0, metadata=bounds(0.0, 1.0))
    #: fuse one voltage sample per this interval [s] (0: every sample)
    measurement_interval_s: float = field(default=0.0, metadata=bounds(0.0, 1e4))


@dataclass(frozen=True)
class MotorUnitSettings:
    """One motor and the inverter that drives it."""

    name: str
    inverter: str


@dataclass(frozen=True)
class MotorSettings:
    """Motors: thermal parameter file, ratings, and the AC-current convention of the inverter."""

    max_current_a: float = field(metadata=bounds(0.0, 5000.0, min_exclusive=True))
    t_max_c: float = field(metadata=bounds(0.0, 300.0))
    pole_pairs: int = field(metadata=bounds(1, 100))
    #: Motor thermal parameter file; "" when no thermal model is configured (then no units).
    thermal_params: str = ""
    units: tuple[MotorUnitSettings, ...] = ()
    max_speed_rpm: float = field(default=1e5, metadata=bounds(0.0, 1e6, min_exclusive=True))
    initial_temp_c: float = field(default=-300.0, metadata=bounds(-300.0, 300.0))


@dataclass(frozen=True)
class DeratingPoint:
    """Cell-temperature derating: fraction of the rated current allowed at ``temp_c``."""

    temp_c: float
    fraction: float = field(metadata=bounds(0.0, 1.0))


@dataclass(frozen=True)
class LimitSettings:
    """Limits: horizons, hardware maxima, safe values, slew rates, uncertainty margin."""

    horizons_s: tuple[float, ...] = field(default=(2.0, 10.0, 30.0), metadata=bounds(0.0, 3600.0))
    published_horizon_s: float = field(default=10.0, metadata=bounds(0.0, 3600.0))
    motor_horizon_s: float = field(default=30.0, metadata=bounds(0.0, 36000.0))
    pack_discharge_max_a: float = field(default=1e4, metadata=bounds(0.0, 1e5))
    pack_charge_max_a: float = field(default=1e4, metadata=bounds(0.0, 1e5))
    safe_discharge_current_a: float = field(default=0.0, metadata=bounds(0.0, 1e5))
    safe_charge_current_a: float = field(default=0.0, metadata=bounds(0.0, 1e5))
    safe_motor_current_a: float = field(default=0.0, metadata=bounds(0.0, 1e5))
    limp_discharge_current_a: float = field(default=0.0, metadata=bounds(0.0, 1e5))
    increase_rate_a_per_s: float = field(
        default=100.0, metadata=bounds(0.0, 1e6, min_exclusive=True)
    )
    motor_increase_rate_a_per_s: float = field(
        default=100.0, metadata=bounds(0.0, 1e6, min_exclusive=True)
    )
    hysteresis_a: float = field(default=1.0, metadata=bounds(0.0, 1e4))
    soc_sigma_k: float = field(default=2.0, metadata=bounds(0.0, 10.0))
    voltage_sigma_k: float = field(default=0.0, metadata=bounds(0.0, 10.0))
    use_bms_limits: bool = True
    derating: tuple[DeratingPoint, ...] = ()
    #: A cell temperature that moves towards less derating must move this far before it counts
    #: (BMS temperatures come in 1 °C steps; without it the limit chatters between two steps).
    derating_deadband_k: float = field(default=1.5, metadata=bounds(0.0, 20.0))
    split: str = field(default="equal", metadata=bounds(choices=("equal", "demand")))


@dataclass(frozen=True)
class PlausibilitySettings:
    """Cross-checks between redundant measurements; a persistent mismatch is IMPLAUSIBLE_INPUT.

    A threshold of 0 disables that check. Mismatches must persist for the given time (s) so that
    frames sampled at different instants during a current step do not trip them.
    """

    current_mismatch_a: float = field(default=40.0, metadata=bounds(0.0, 1e4))
    voltage_mismatch_v: float = field(default=25.0, metadata=bounds(0.0, 1e4))
    cell_sum_mismatch_v: float = field(default=15.0, metadata=bounds(0.0, 1e4))
    persist_s: float = field(default=0.5, metadata=bounds(0.0, 60.0))


@dataclass(frozen=True)
class EnergySettings:
    """Race energy manager inputs (Quilici et al. (2026) predictive power management)."""

    race_distance_m: float = field(default=22_000.0, metadata=bounds(0.0, 1e7))
    lap_length_m: float = field(default=1000.0, metadata=bounds(0.0, 1e6, min_exclusive=True))
    gear_ratio: float = field(default=1.0, metadata=bounds(0.0, 100.0, min_exclusive=True))
    wheel_radius_m: float = field(default=0.25, metadata=bounds(0.0, 2.0, min_exclusive=True))


@dataclass(frozen=True)
class RecordingSettings:
    """Recording of every received and sent frame (python-can writers; off the hot path)."""

    enabled: bool = False
    path: str = "powerctl-recording.log"
    flush_interval_s: float = field(default=1.0, metadata=bounds(0.0, 3600.0, min_exclusive=True))
    rotate_max_bytes: int = field(default=0, metadata=bounds(0, 2**40))


@dataclass(frozen=True)
class TelemetryCommandSettings:
    """Remote commands over Zenoh (``<key_prefix>/<vehicle>/cmd/<name>``), off by default.

    Enabling them requires TLS with client certificates (mTLS) and Zenoh access control: the
    telemetry session then listens only on ``tls/`` endpoints (``telemetry.listen``, default
    ``tls/127.0.0.1:17449``), and only clients whose certificate common name is listed may put on
    the listed command keys. Paths are relative to the config file.
    """

    enabled: bool = False
    #: PEM certificate and private key of this vehicle's telemetry endpoint.
    tls_certificate: str = ""
    tls_private_key: str = ""
    #: PEM CA certificate that signed the vehicle's and every client's certificate.
    tls_root_ca_certificate: str = ""
    #: Certificate common names allowed to send commands (at least one when enabled).
    allowed_cert_common_names: tuple[str, ...] = ()
    #: Certificate common names allowed to read the state; empty: any client with a CA-signed
    #: certificate.
    reader_cert_common_names: tuple[str, ...] = ()
    #: Command names allowed (each must be one of KNOWN_COMMANDS).
    allowed_commands: tuple[str, ...] = ("race_distance_m",)
    #: Accepted range of a remote ``race_distance_m`` [m].
    race_distance_min_m: float = field(
        default=1000.0, metadata=bounds(0.0, 1e7, min_exclusive=True))
    race_distance_max_m: float = field(
        default=100_000.0, metadata=bounds(0.0, 1e7, min_exclusive=True))


@dataclass(frozen=True)
class TelemetrySettings:
    """Zenoh telemetry (publish-only unless remote commands are explicitly enabled)."""

    enabled: bool = False
    key_prefix: str = "powerctl"
    rate_hz: float = field(default=10.0, metadata=bounds(0.0, 1000.0, min_exclusive=True))
    queue_length: int = field(default=64, metadata=bounds(1, 100_000))
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    commands: TelemetryCommandSettings = field(default_factory=TelemetryCommandSettings)


@dataclass(frozen=True)
class Settings:
    """One vehicle configuration file."""

    vehicle: VehicleSettings
    loop: LoopSettings
    bus: BusSettings
    dbc: DbcSettings
    messages: dict[str, MessageSettings]
    inputs: dict[str, InputMapping]
    battery: BatterySettings
    ekf: EkfSettingsToml
    motor: MotorSettings
    limits: LimitSettings
    inverters: tuple[InverterSettings, ...] = ()
    plausibility: PlausibilitySettings = field(default_factory=PlausibilitySettings)
    energy: EnergySettings = field(default_factory=EnergySettings)
    recording: RecordingSettings = field(default_factory=RecordingSettings)
    telemetry: TelemetrySettings = field(default_factory=TelemetrySettings)
    #: Directory of the config file: relative paths inside it resolve against this.
    base_dir: str = "."
    source: str = "<memory>"

    def resolve(self, relative: str) -> Path:
        """Resolve a path written in the config file relative to that file's directory."""
        p = Path(relative)
        return p if p.is_absolute() else Path(self.base_dir) / p
