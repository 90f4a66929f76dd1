# @package _global_
# No BatchNorm in the branch, no LayerNorm or dropout in the head (SiLU stays).
model:
  estimator:
    batch_norm: false
    head_norm: false
  tags: {ablation: layers}
