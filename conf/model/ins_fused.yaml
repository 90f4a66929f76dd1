# @package _global_
# The IMU-aided velocity filter (conf/model/ins.yaml: state [v, accelerometer bias], propagated by the IMU means over
# each DVL interval) whose measurement is another estimator's velocity v_m with the covariance R_m it reports
# (dvl_deeponet/models/fused.py): H = [I_3, 0], R = R_m at each epoch, no update where v_m is undefined. The
# measurement is an option of conf/measurement/ (ls by default; kf, ls_calibrated, or a learned one with a variance
# head, cnn_kf_aug, which the run trains):
#   python -m dvl_deeponet.run model=ins_fused measurement=kf variant=III
# Serves I and III (it needs the IMU). (q_v, q_b) are chosen on the validation trajectories: before training for a
# model-based measurement, with the kept weights for a learned one.
defaults:
  - _self_
  - /measurement: ls         # after _self_: the measurement names the model and sets its sub-window

data:
  window: 20                 # the longest window eval_from = 19 allows: the filter's epochs and the measurement's
  attitude:
    source: ins              # the vehicle's navigation attitude: u_acc = C f + b + g_b, u_gyro = C omega
    sync: true               # on the IMU's clock: each trajectory's attitude offset estimated from its inputs
model:
  order: {paper: 1.6, beyond: 1.6}  # not in the paper: after the IMU-aided filter
  estimator:
    _target_: dvl_deeponet.models.fused.FusedFilter
    window: ${data.window}
    measurement_window: 1    # L: the measurement's sub-windows; the filter runs over data.window - L + 1 epochs
    process_noise: 0.05      # q_v, m/s per epoch; the best of grid_q_v on validation replaces it (in the checkpoint)
    bias_noise: 0.001        # q_b, m/s^2 per epoch; likewise from grid_q_b
    dt_s: 1.0                # A-KIT's DVL interval (1.0025 s), one epoch
    prior_std: 10.0          # m/s: a weak prior on v at the filter's first epoch
    bias_std: 0.05           # m/s^2: the prior on the accelerometer bias left after the alignment fit
    grid_q_v: [0.005, 0.01, 0.02, 0.04, 0.08, 0.15]
    grid_q_b: [0.0003, 0.001, 0.003, 0.01]
