# @package _global_
# Velocity Kalman filter in beam space (random walk, R = sigma^2 I): model-based, serves I, II and III.
# Its process noise is chosen on the validation trajectories from `grid`; its memory is the window.
data:
  window: 20                 # the longest window eval_from = 19 allows: the filter's history
model:
  name: kf
  display: Kalman filter
  order: {paper: 1, beyond: 1}  # not in the paper: after LS
  estimator:
    _target_: dvl_deeponet.models.kalman.KalmanFilter
    process_noise: 0.05      # q, m/s per epoch; the best of `grid` on validation replaces it (in the checkpoint)
    sigma: ${data.noise.sigma}
    prior_std: 10.0
    grid: [0.01, 0.02, 0.03, 0.05, 0.08, 0.12, 0.2]
    beam_angle_deg: ${data.beam_angle_deg}
    azimuths_deg: ${data.azimuths_deg}
