# @package _global_
# Beyond the paper: every scenario on every split, the paper's DeepONet against least squares, the
# Kalman filter and DeepONet in residual form (on LS for I/II; on the KF for any beams, also trained on
# fresh noise every epoch), and Vanilla-CNN on the KF with fresh noise;
# DeepONet and that CNN also behind the KF gate and the beam gate (conf/safeguard); for navigation
# calibrated LS, the IMU-aided filter and that CNN anchored to calibrated LS. Jobs an estimator cannot serve
# (LS or the LS residual under variant III's outages) are skipped.
#   python -m dvl_deeponet.run -m experiment=beyond [seeds=5]
study: beyond
members: ${seeds}  # a job trains a block of seeds: as one model where the estimator allows it (members.py)
hydra:
  sweeper:
    params:
      variant: I,II,III
      split: S1,S2,S3
      model: ls,ls_calibrated,kf,ins,deeponet,deeponet_gate,deeponet_beam_gate,deeponet_ls,deeponet_kf,deeponet_kf_aug,cnn_kf_aug,cnn_kf_aug_gate,cnn_kf_aug_beam_gate,cnn_kf_aug_anchored
      seed: range(0,${seeds},${members})  # one job per block of `members` seeds (train.seed_block)
