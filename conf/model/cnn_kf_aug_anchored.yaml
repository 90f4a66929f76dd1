# @package _global_
# Vanilla-CNN on the Kalman filter with fresh noise (conf/model/cnn_kf_aug.yaml) on calibrated LS's low frequencies
# (models/anchor.py): its own window of 10 epochs, the anchoring span A chosen on validation from `spans` after
# training (A <= 11, so data.window = 10 + 11 - 1). The means turn with the gyro's yaw where there is an IMU.
defaults:
  - cnn_kf_aug
  - _self_

data:
  window: 20
model:
  name: cnn-kf-aug-anchored
  display: Vanilla-CNN on KF (residual), fresh noise, anchored to calibrated LS
  order: {paper: 8, beyond: 11}
  estimator:
    window: 10               # the CNN's own window: data.window - max(spans) + 1
  anchor:
    _target_: dvl_deeponet.models.anchor.Anchored
    spans: [1, 2, 3, 5, 8, 11]
    window: ${data.window}
    rotate: ${variant.use_imu}   # turn the means with the gyro's yaw; variant II has no IMU: the body frame
    beam_angle_deg: ${data.beam_angle_deg}
    azimuths_deg: ${data.azimuths_deg}
