# @package _global_
# The fused filter's measurement (conf/model/ins_fused.yaml): the beam-space Kalman filter (conf/model/kf.yaml) over
# sub-windows of 10 epochs, its posterior as R_m; its q is chosen on the validation sub-windows before (q_v, q_b).
# Consecutive sub-windows overlap, so their errors are correlated, which the fused filter's R does not say: its own
# posterior is then too small, and its recalibration on validation (covariance_scale) is what widens it.
model:
  name: ins-fused-kf
  display: IMU-aided filter fusing the Kalman filter
  estimator:
    measurement_window: 10   # the Kalman filter's memory; the fused filter runs over the last 11 epochs
  measurement:
    estimator:
      _target_: dvl_deeponet.models.kalman.KalmanFilter
      process_noise: 0.05
      sigma: ${data.noise.sigma}
      prior_std: 10.0
      grid: [0.01, 0.02, 0.03, 0.05, 0.08, 0.12, 0.2]
      beam_angle_deg: ${data.beam_angle_deg}
      azimuths_deg: ${data.azimuths_deg}
