# @package _global_
# Paper Table 4, noise-resilient estimation: IMU + noisy DVL (variant I) on split S1.
# The Kalman filter (model=kf) is a row the paper does not have.
#   python -m dvl_deeponet.run -m experiment=noise_resilient [seeds=5]
defaults:
  - override /variant: I
  - override /split: S1

study: noise_resilient
members: ${seeds}  # a job trains a block of seeds: as one model where the estimator allows it (members.py)
hydra:
  sweeper:
    params:
      model: ls,kf,cnn,beamsnet_v1,deeponet
      seed: range(0,${seeds},${members})  # one job per block of `members` seeds (train.seed_block)
