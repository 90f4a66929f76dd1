# @package _global_
# IMU-aided velocity Kalman filter: state [v, accelerometer bias], propagated over each DVL interval
# by the gravity-compensated IMU means u_k (dv/dt = a - b - omega x v), updated by the available calibrated beams
# (R = sigma^2 I). Model-based, serves I and III (it needs the IMU). The beam calibration is fitted on the
# training trajectories, (q_v, q_b) chosen on the validation trajectories; its memory is the window.
data:
  window: 20                 # the longest window eval_from = 19 allows: the filter's history
  attitude:
    source: ins              # the vehicle's navigation attitude: u_acc = C f + b + g_b, u_gyro = C omega
    sync: true               # on the IMU's clock: each trajectory's attitude offset estimated from its inputs
model:
  name: ins
  display: IMU-aided velocity filter
  order: {paper: 1.5, beyond: 1.5}  # not in the paper: after the Kalman filter
  estimator:
    _target_: dvl_deeponet.models.inertial.InertialFilter
    process_noise: 0.05      # q_v, m/s per epoch; the best of grid_q_v on validation replaces it (in the checkpoint)
    bias_noise: 0.001        # q_b, m/s^2 per epoch; likewise from grid_q_b
    sigma: ${data.noise.sigma}
    dt_s: 1.0                # A-KIT's DVL interval (1.0025 s), one epoch
    prior_std: 10.0          # m/s: a weak prior on v at the window's first epoch
    bias_std: 0.05           # m/s^2: the prior on the accelerometer bias left after the alignment fit
    calibrate: true          # per-beam scale and bias fitted on the training windows
    grid_q_v: [0.005, 0.01, 0.02, 0.04, 0.08, 0.15]
    grid_q_b: [0.0003, 0.001, 0.003, 0.01]
    beam_angle_deg: ${data.beam_angle_deg}
    azimuths_deg: ${data.azimuths_deg}
