# @package _global_
# The fused filter's measurement (conf/model/ins_fused.yaml): classical LS on the current beams (eq. 4) with its
# analytic covariance sigma^2 (H^T M H)^-1; undefined (no update) at epochs with fewer than three beams.
model:
  name: ins-fused-ls
  display: IMU-aided filter fusing LS
  estimator:
    measurement_window: 1    # LS reads the current epoch alone
  measurement:
    estimator:
      _target_: dvl_deeponet.models.least_squares.LeastSquares
      beam_angle_deg: ${data.beam_angle_deg}
      azimuths_deg: ${data.azimuths_deg}
      sigma: ${data.noise.sigma}
