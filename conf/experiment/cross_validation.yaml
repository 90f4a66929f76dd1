# @package _global_
# Paper Table 8, three-fold cross-validation of the noise-resilient scenario (variant I) on S1, S2, S3.
# The Kalman filter (model=kf) is a row the paper does not have.
#   python -m dvl_deeponet.run -m experiment=cross_validation [seeds=5]
defaults:
  - override /variant: I

study: cross_validation
members: ${seeds}  # a job trains a block of seeds: as one model where the estimator allows it (members.py)
hydra:
  sweeper:
    params:
      model: ls,kf,beamsnet_v1,deeponet
      split: S1,S2,S3
      seed: range(0,${seeds},${members})  # one job per block of `members` seeds (train.seed_block)
