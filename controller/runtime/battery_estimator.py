"""Pack-level wrapper of the cell SoC EKF: converts pack signals to cell level at the edge."""

from __future__ import annotations

import math

from controller.battery.ecm import soc_from_ocv
from controller.battery.ekf import EkfSettings, SocEkf, check_slow_branch_sigma
from controller.battery.params import CellParameters
from controller.config.settings import Settings
from controller.errors import ConfigError, DataError


class BatteryEstimator:
    """SoC EKF of the pack's average cell. Discharge current positive (as the models).

    The filter starts at the first valid voltage: from ``battery.initial_soc_fraction`` when it is
    set (≥ 0), else from the OCV inverted at the measured voltage (corrected for the R0 drop).
    """

    def __init__(self, settings: Settings, cell: CellParameters) -> None:
        b, e = settings.battery, settings.ekf
        self.cell = cell
        self.n_series = b.n_series
        self.n_parallel = b.n_parallel
        self.initial_soc = b.initial_soc_fraction
        self.ekf_settings = EkfSettings(
            soc_process_noise=e.soc_process_noise,
            rc_process_noise_v=e.rc_process_noise_v,
            voltage_noise_v=e.voltage_noise_v,
            initial_soc_sigma=e.initial_soc_sigma,
            initial_rc_sigma_v=e.initial_rc_sigma_v,
            slow_branch_tau_s=e.slow_branch_tau_s,
            model_error_noise_scale=e.model_error_noise_scale,
            model_error_bias_tau_s=e.model_error_bias_tau_s,
            initial_slow_sigma_v=e.initial_slow_sigma_v,
            measurement_interval_s=e.measurement_interval_s,
        )
        for key, value in (("model_error_noise_scale", e.model_error_noise_scale),
                           ("model_error_bias_tau_s", e.model_error_bias_tau_s)):
            if value > 0.0 and cell.voltage_margin is None:
                raise ConfigError(
                    f"{settings.source}: ekf.{key} = {value:g} needs a cell file with a "
                    f"voltage_margin (model-error term); '{cell.name}' has none: set it to 0 or "
                    "use such a cell file")
        try:  # at start, not at the first frame
            check_slow_branch_sigma(cell, self.ekf_settings)
        except DataError as exc:
            raise ConfigError(f"{settings.source}: {exc}") from None
        self.ekf: SocEkf | None = None
        self.temp_c = 25.0

    @property
    def ready(self) -> bool:
        """Whether the filter has state (after the first valid voltage)."""
        return self.ekf is not None

    def update(
        self,
        pack_current_a: float,
        pack_voltage_v: float,
        voltage_valid: bool,
        temp_c: float,
        dt_s: float,
    ) -> None:
        """One step: predict with the current, fuse the voltage when valid."""
        if temp_c == temp_c:
            self.temp_c = temp_c
        cell_i = pack_current_a / self.n_parallel
        cell_v = pack_voltage_v / self.n_series
        ekf = self.ekf
        if ekf is None:
            if not voltage_valid or cell_i != cell_i:
                return
            if self.initial_soc >= 0.0:
                soc0 = self.initial_soc
            else:
                r0 = self.cell.r0_ohm(0.5, self.temp_c)
                soc0 = soc_from_ocv(self.cell, cell_v + r0 * cell_i, self.temp_c)
            self.ekf = SocEkf(self.cell, self.ekf_settings, soc0)
            return
        if cell_i != cell_i:
            cell_i = 0.0
        ekf.step(cell_i, cell_v if voltage_valid else math.nan, self.temp_c, dt_s, voltage_valid)

    def widen_for_current_bias(self, pack_current_sigma_a: float, dt_s: float) -> None:
        """Widen the SoC σ for a step predicted with a pack current known only to within
        ``pack_current_sigma_a`` [A] (a bias, so σ grows by σ_I·Δt/Q per step)."""
        ekf = self.ekf
        if ekf is None or not (pack_current_sigma_a > 0.0 and dt_s > 0.0):
            return
        q_as = self.cell.capacity_ah(self.temp_c) * 3600.0
        ekf.widen_soc_sigma(pack_current_sigma_a / self.n_parallel * dt_s / q_as)

    @property
    def soc(self) -> float:
        """SoC estimate [fraction]; NaN before the first valid voltage."""
        return self.ekf.soc if self.ekf is not None else math.nan

    @property
    def soc_sigma(self) -> float:
        """1-σ SoC uncertainty [fraction]."""
        return self.ekf.soc_sigma if self.ekf is not None else math.nan

    @property
    def pack_ocv_v(self) -> float:
        """Pack open-circuit voltage at the estimate [V]."""
        return self.ekf.ocv_v * self.n_series if self.ekf is not None else math.nan

    @property
    def nis(self) -> float:
        """Normalised innovation squared of the last update (NaN if skipped)."""
        return self.ekf.nis if self.ekf is not None else math.nan
