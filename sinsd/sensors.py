"""The MEMS IMU's error prior and white noise: the paper's sensor tables.

Per axis, a gyro reads ω̃ = (1 + s_ω) ω + b_ω + n_ω and an accelerometer ã = (1 + s_a) a + b_a + n_a;
the scale factors s and biases b are first-order Gauss–Markov processes about the table's mean
with the table's SD (docs/model.md). Both state models and the simulator take these values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def vec3(x: float | tuple[float, float, float] | Array) -> Array:
    return np.broadcast_to(np.asarray(x, dtype=float), (3,)).copy()


@dataclass(frozen=True)
class SensorErrors:
    """Prior of the IMU's errors (the paper's Table 1/2) and its white noise.

    Means and SDs are per axis (a scalar applies to all three). ``sigma_accel_mps2`` and
    ``sigma_gyro_radps`` are the white-noise SD of one observation as the filter sees it.
    """

    accel_noise_sd: float = 0.00170  # m/s^2, white noise SD of one reading
    gyro_noise_sd: float = 0.00375  # rad/s
    accel_scale_mean: float = 0.01200
    gyro_scale_mean: float = 0.00200
    accel_bias_mean: float = -0.02000  # m/s^2
    gyro_bias_mean: float = -0.00250  # rad/s
    accel_scale_sd: float = 0.00200
    gyro_scale_sd: float = 0.00020
    accel_bias_sd: float = 0.03000  # m/s^2
    gyro_bias_sd: float = 0.00300  # rad/s
    tau_scale_s: float = 3 * 3600.0  # Gauss–Markov correlation time of scale factors
    tau_bias_s: float = 3 * 3600.0  # Gauss–Markov correlation time of biases

    def mean_vector(self) -> Array:
        """Prior mean of x[16:28] = (s_a, s_ω, b_a, b_ω)."""
        return np.concatenate([vec3(self.accel_scale_mean), vec3(self.gyro_scale_mean),
                               vec3(self.accel_bias_mean), vec3(self.gyro_bias_mean)])

    def sd_vector(self) -> Array:
        """Prior (and Gauss–Markov stationary) SD of x[16:28]."""
        return np.concatenate([vec3(self.accel_scale_sd), vec3(self.gyro_scale_sd),
                               vec3(self.accel_bias_sd), vec3(self.gyro_bias_sd)])

    def tau_vector(self) -> Array:
        return np.repeat([self.tau_scale_s, self.tau_scale_s, self.tau_bias_s,
                          self.tau_bias_s], 3)

    def obs_noise_sd(self) -> Array:
        """SD of one 6-D observation [accel m/s², gyro rad/s]."""
        return np.concatenate([vec3(self.accel_noise_sd), vec3(self.gyro_noise_sd)])


# The paper's two sensor tables (docs/model.md, "Sensor tables").
TABLE1 = SensorErrors()
TABLE2 = SensorErrors(accel_noise_sd=0.00172, gyro_noise_sd=0.00310, accel_scale_mean=0.01170,
                      gyro_scale_mean=0.00190, accel_bias_mean=-0.01950,
                      gyro_bias_mean=-0.00242, accel_scale_sd=0.00183, gyro_scale_sd=0.00019,
                      accel_bias_sd=0.02800, gyro_bias_sd=0.00296)
SENSOR_TABLES: dict[str, SensorErrors] = {"table1": TABLE1, "table2": TABLE2}
