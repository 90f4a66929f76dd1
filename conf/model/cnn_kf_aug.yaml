# @package _global_
# Vanilla-CNN in residual form on the Kalman filter, trained on fresh beam noise every epoch:
# v_hat = v_KF + head(branch(B_k)). Without DeepONet's trunk over tau it cannot key its correction to the
# time within a training trajectory. Serves I, II and III (the filter takes any number of beams).
defaults:
  - cnn@model
  - physics/kf
  - _self_

data:
  window: 10
  noise:
    resample_train: true
model:
  name: cnn-kf-aug
  display: Vanilla-CNN on KF (residual), fresh noise
  order: {paper: 8, beyond: 8}
  estimator:
    variants: [I, II, III]
