# @package _global_
# Vanilla-CNN on the Kalman filter with fresh noise (conf/model/cnn_kf_aug.yaml) trained with the drift loss:
# eq. 34 + lambda_d L_d, L_d the displacement error of runs of 32 consecutive epochs (module.displacement_loss).
# The per-epoch network and its window are unchanged, so predict, stream and export are too.
defaults:
  - cnn_kf_aug
  - _self_

data:
  chunk: 32                  # a mini-batch of 128 is four runs of 32 consecutive epochs
model:
  loss:
    lambda_drift: 1.0        # S1 validation, seeds 0-1: 1 and 10 alike on drift (1.3-1.5 x LS), 10 costs VRMSE
  name: cnn-kf-aug-drift
  display: Vanilla-CNN on KF (residual), fresh noise, drift loss
  order: {paper: 8, beyond: 12}
