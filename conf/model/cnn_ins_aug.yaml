# @package _global_
# Vanilla-CNN in residual form on the IMU-aided velocity filter, trained on fresh beam noise every epoch:
# v_hat = v_INS + head(branch(B_k)). Serves I and III (the filter takes any number of beams but needs the IMU).
# With data.attitude.source=ins the branch reads the gravity-compensated IMU too.
defaults:
  - cnn@model
  - physics/ins
  - _self_

data:
  window: 20                 # the filter's memory as in conf/model/ins.yaml (the CNN takes any window >= 1)
  attitude:
    source: ins
    sync: true               # as in conf/model/ins.yaml: the attitude on the IMU's clock
  noise:
    resample_train: true
model:
  name: cnn-ins-aug
  display: Vanilla-CNN on IMU filter (residual), fresh noise
  order: {paper: 8, beyond: 8.5}
  estimator:
    variants: [I, III]
