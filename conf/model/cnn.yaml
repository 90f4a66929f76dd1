# Vanilla-CNN (Tables 4-5): DeepONet's branch CNN and head on the same window, no trunk, no physics loss.
name: cnn
display: Vanilla-CNN
order: {paper: 2}
estimator:
  _target_: dvl_deeponet.models.cnn.VanillaCNN
  in_channels: ${variant.branch_dim}
  window: ${data.window}
  branch_channels: [32, 64, 64]
  kernel_size: 3
  p: 128
  head_hidden: [128, 64]
loss:
  lambda_vel: 1.0
  lambda_ls: 0.0
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 1.0e-3
  fused: true              # torch's fused CPU Adam, one kernel per tensor: ~20 % faster steps, equal to rounding
