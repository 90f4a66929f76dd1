# @package _global_
# Paper Fig. 5, window ablation: DVL-DeepONet-I on split S1 with W = 2, 4, ..., 20.
#   python -m dvl_deeponet.run -m experiment=window_ablation [seeds=5]
defaults:
  - override /variant: I
  - override /split: S1
  - override /model: deeponet

study: window_ablation
members: ${seeds}  # the seeds of a vectorizable estimator train as one model, in the job of seed 0 (train.seed_block)
hydra:
  sweeper:
    params:
      data.window: range(2,21,2)
      seed: range(0,${seeds})
