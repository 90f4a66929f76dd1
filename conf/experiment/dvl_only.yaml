# @package _global_
# Paper Table 5, DVL-only learning: four noisy beams, no IMU (variant II) on split S1.
# The Kalman filter (model=kf) is a row the paper does not have.
#   python -m dvl_deeponet.run -m experiment=dvl_only [seeds=5]
defaults:
  - override /variant: II
  - override /split: S1

study: dvl_only
members: ${seeds}  # a job trains a block of seeds: as one model where the estimator allows it (members.py)
hydra:
  sweeper:
    params:
      model: ls,kf,cnn,beamsnet_v2,deeponet
      seed: range(0,${seeds},${members})  # one job per block of `members` seeds (train.seed_block)
