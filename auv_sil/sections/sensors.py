"""The `sensors` section: noise, bias, rates, outliers and dropouts of the vehicle's sensors."""

from dataclasses import dataclass

from auv_sil.sections.validation import require


@dataclass(frozen=True)
class SensorsConfig:
    """Defaults from DUNE, UUV Simulator and HoloOcean (docs/sources.md)."""

    heading_noise_deg: float = 0.5
    """AHRS heading noise, 1 sigma, deg."""
    yaw_rate_noise_deg_s: float = 0.05
    """Gyro yaw-rate noise, 1 sigma, deg/s."""
    yaw_rate_bias_deg_h: float = 1.0
    """Constant gyro bias, deg/h."""
    position_rate_hz: float = 1.0
    """Position fixes (USBL / DVL-aided INS) per second, on a fixed grid from the first reading."""
    position_noise_m: float = 1.0
    """Position fix noise per axis, 1 sigma, m."""
    position_outlier_probability: float = 0.05
    """Probability that a fix is an outlier."""
    position_outlier_m: float = 20.0
    """Outlier error per axis, 1 sigma, m (replaces position_noise_m in an outlier fix)."""
    position_dropout_probability: float = 0.05
    """Probability that a due fix is missing (dropped out)."""
    velocity_noise_m_s: float = 0.02
    """DVL velocity noise per axis, 1 sigma, m/s."""
    depth_noise_m: float = 0.1
    """Depth noise, 1 sigma, m."""

    def __post_init__(self) -> None:
        for key in ("heading_noise_deg", "yaw_rate_noise_deg_s", "yaw_rate_bias_deg_h",
                    "position_noise_m", "position_outlier_m", "velocity_noise_m_s", "depth_noise_m"):
            require(getattr(self, key) >= 0, key, f"must be >= 0, got {getattr(self, key)}")
        require(0 < self.position_rate_hz <= 50, "position_rate_hz", f"must be in (0, 50], got {self.position_rate_hz}")
        for key in ("position_outlier_probability", "position_dropout_probability"):
            require(0 <= getattr(self, key) < 1, key, f"must be in [0, 1), got {getattr(self, key)}")
