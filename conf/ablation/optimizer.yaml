# @package _global_
# AdamW's default weight decay 0.01 and no gradient clipping (this project's).
module:
  gradient_clip_norm: null
model:
  optimizer:
    weight_decay: 0.01
  tags: {ablation: optimizer}
