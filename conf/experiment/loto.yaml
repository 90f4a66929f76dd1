# @package _global_
# Leave-one-trajectory-out: 13 folds, each trajectory the test trajectory once, validation on the two
# before it cyclically, training on the other ten (conf/split/loto.yaml). LS, the Kalman filter, the paper's
# DeepONet and the best learned estimators of the beyond study (the residuals on the Kalman filter trained on
# fresh noise), the paper's DeepONet and the Vanilla-CNN residual also behind the KF gate and the beam gate
# (conf/safeguard); for navigation calibrated LS, the IMU-aided filter and the residual CNN anchored to
# calibrated LS. Scenario I by default; `variant=I,II,III` sweeps the three (LS is skipped under III, the IMU filter
# under II).
#   python -m dvl_deeponet.run -m experiment=loto [seeds=5] [variant=I,II,III]
defaults:
  - override /split: loto

study: loto
members: ${seeds}  # a job trains a block of seeds: as one model where the estimator allows it (members.py)
hydra:
  sweeper:
    params:
      split.fold: range(1,14)
      model: ls,ls_calibrated,kf,ins,deeponet,deeponet_gate,deeponet_beam_gate,deeponet_kf_aug,cnn_kf_aug,cnn_kf_aug_gate,cnn_kf_aug_beam_gate,cnn_kf_aug_anchored
      seed: range(0,${seeds},${members})  # one job per block of `members` seeds (train.seed_block)
