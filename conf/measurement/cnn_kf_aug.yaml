# @package _global_
# The fused filter's measurement (conf/model/ins_fused.yaml): the Vanilla-CNN in residual form on the Kalman filter,
# trained on fresh beam noise (conf/model/cnn_kf_aug.yaml), with a variance head (conf/uncertainty/head.yaml) whose
# diagonal covariance is R_m. The run trains it on the last 10 epochs of each window, the fused filter off; after
# training (q_v, q_b) are chosen with the kept weights, and the filter runs over the last 11 epochs.
defaults:
  - /model/physics/kf@model.measurement.physics
  - /uncertainty/head@model.measurement
  - _self_

data:
  noise:
    resample_train: true
model:
  name: ins-fused-cnn-kf-aug
  display: IMU-aided filter fusing Vanilla-CNN on KF (residual, variance head)
  estimator:
    measurement_window: 10   # the CNN's window (conf/model/cnn_kf_aug.yaml)
  measurement:
    estimator:
      _target_: dvl_deeponet.models.cnn.VanillaCNN
      in_channels: ${variant.branch_dim}
      window: ${model.estimator.measurement_window}
      branch_channels: [32, 64, 64]
      kernel_size: 3
      p: 128
      head_hidden: [128, 64]
      variants: [I, II, III]
    variance:
      window: ${model.estimator.measurement_window}
  loss:
    lambda_vel: 1.0
    lambda_ls: 0.0
  optimizer:
    _target_: torch.optim.AdamW
    _partial_: true
    lr: 1.0e-3
    fused: true
