# @package _global_
# Paper Fig. 5, window ablation: DVL-DeepONet-I on split S1 with W = 2, 4, ..., 20.
#   python -m dvl_deeponet.run -m experiment=window_ablation [seeds=5]
defaults:
  - override /variant: I
  - override /split: S1
  - override /model: deeponet

study: window_ablation
members: ${seeds}  # a job trains a block of seeds: as one model where the estimator allows it (members.py)
hydra:
  sweeper:
    params:
      data.window: range(2,21,2)
      seed: range(0,${seeds},${members})  # one job per block of `members` seeds (train.seed_block)
