# @package model.physics
# The Kalman filter (conf/model/kf.yaml) as the physics estimate of a residual model; its process noise is
# tuned on the validation trajectories before training.
_target_: dvl_deeponet.models.kalman.KalmanFilter
process_noise: 0.08
sigma: ${data.noise.sigma}
grid: [0.02, 0.03, 0.05, 0.08, 0.12, 0.2]
beam_angle_deg: ${data.beam_angle_deg}
azimuths_deg: ${data.azimuths_deg}
