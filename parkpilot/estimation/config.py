"""EkfConfig: the filter's model of the car's sensors (datasheet / calibration values, never ground truth),
its gating, relocalisation and history settings. SI units; angles in rad."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class EkfConfig:
    # --- IMU (drives the prediction) -------------------------------------------------------------
    gyro_noise_density: float = 0.01 * _DEG     # rad/s/sqrt(Hz) white rate noise
    gyro_sample_sigma: float = 0.1 * _DEG       # rad/s, one sample (used by the kinematic pseudo-measurement)
    gyro_scale_sigma: float = 0.005             # unmodelled scale-factor error: yaw noise grows with |rate|
    gyro_bias_walk: float = 0.005 * _DEG        # rad/s/sqrt(s)
    accel_noise_density: float = 0.005          # m/s^2/sqrt(Hz) (0.05 m/s^2 per sample at 100 Hz)
    accel_model_density: float = 0.02           # m/s^2/sqrt(Hz): road grade, pitch, mounting - not modelled
    accel_bias_walk: float = 0.001              # m/s^2/sqrt(s)
    pos_noise_density: float = 0.005            # m/sqrt(s): slip and path-model error of the bicycle model
    wheel_scale_walk: float = 1e-5              # 1/sqrt(s): tyre radius changes only slowly
    max_predict_dt: float = 0.05                # s, longest single prediction step (IMU gaps are split)

    # --- wheel speed ------------------------------------------------------------------------------
    wheel_sigma: float = 0.02                   # m/s
    wheel_resolution: float = 0.03              # m/s quantisation
    wheel_min_speed: float = 0.08               # m/s: below this the sensor reads 0
    wheel_reset_s: float = 1.0                  # all wheel samples rejected this long -> reset v (counted)

    # --- steering: kinematic yaw-rate pseudo-measurement  yaw_rate = v tan(delta) / L --------------
    steering_sigma: float = 0.12 * _DEG         # rad at the steering wheel (noise + quantisation)
    kin_sigma: float = 0.003                    # rad/s: steering lag within a sample, compliance
    kin_rel_sigma: float = 0.05                 # relative error of v tan(delta)/L (tyre slip, ratio curve)

    # --- GNSS/INS: white + first-order Gauss-Markov error (augmented states) ------------------------
    gnss_white_sigma: float = 0.30              # m per axis
    gnss_gm_sigma: float = 0.15                 # m per axis
    gnss_gm_tau_s: float = 1.0
    gnss_yaw_white_sigma: float = 0.2 * _DEG
    gnss_yaw_gm_sigma: float = 0.3 * _DEG
    gnss_yaw_gm_tau_s: float = 10.0
    gnss_scale_by_reported: bool = True         # inflate R when the receiver reports worse accuracy

    # --- initial uncertainty -----------------------------------------------------------------------
    init_sigma_v: float = 0.5
    init_sigma_gyro_bias: float = 0.5 * _DEG
    init_sigma_accel_bias: float = 0.1
    init_sigma_wheel_scale: float = 0.01
    init_sigma_steer_offset: float = 2.0 * _DEG / 15.0   # road-wheel rad (2 deg at the steering wheel)

    # --- gating and relocalisation -----------------------------------------------------------------
    gate_prob: float = 0.999                    # chi-square quantile of the innovation gate
    reloc_after_s: float = 2.0                  # GNSS rejected this long, all consistent -> relocalise
    reloc_min_samples: int = 10
    reloc_consistency_m: float = 2.0            # rejected innovations within this of their median
    reloc_inflation: float = 4.0                # position variance after relocalisation, x GNSS variance
    reloc_yaw_reset: float = 5.0 * _DEG         # also reset yaw if its median innovation exceeds this

    # --- input hygiene -----------------------------------------------------------------------------
    history_s: float = 1.0                      # late measurements up to this old are fused in place
    max_future_s: float = 0.5                   # a sample stamped later than the bundle by more is invalid
    max_abs_accel: float = 50.0                 # m/s^2; beyond: sensor fault, sample ignored
    max_abs_gyro: float = 5.0                   # rad/s
    max_abs_speed: float = 100.0                # m/s
    max_abs_steering: float = 4.0 * math.pi     # rad at the steering wheel
    max_abs_position: float = 1e7               # m

    def to_dict(self) -> dict:
        return asdict(self)
