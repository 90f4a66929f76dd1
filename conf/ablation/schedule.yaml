# @package _global_
# Neither ReduceLROnPlateau nor early stopping; the best validation VRMSE kept (this project's callbacks).
defaults:
  - override /callbacks: default
module:
  lr_scheduler: null
model:
  tags: {ablation: schedule}
