# @package model.physics
# The IMU-aided velocity filter (conf/model/ins.yaml) as the physics estimate of a residual model; its beam
# calibration is fitted on the training trajectories and (q_v, q_b) chosen on the validation ones before training.
# It reads the IMU as data.attitude gives it: compose it with data.attitude.source=ins (or ahrs).
_target_: dvl_deeponet.models.inertial.InertialFilter
process_noise: 0.05
bias_noise: 0.001
sigma: ${data.noise.sigma}
dt_s: 1.0
prior_std: 10.0
bias_std: 0.05
calibrate: true
grid_q_v: [0.005, 0.01, 0.02, 0.04, 0.08, 0.15]
grid_q_b: [0.0003, 0.001, 0.003, 0.01]
beam_angle_deg: ${data.beam_angle_deg}
azimuths_deg: ${data.azimuths_deg}
