# DVL-DeepONet (section 3, Table 2); the variant picks the branch input.
name: deeponet
# display: the report's name of the estimator; order.<table>: its rank among the rows of the paper's tables
# (paper) and of the beyond/LOTO tables (beyond); no rank: after the ranked ones (dvl_deeponet/runspec.py)
display: DVL-DeepONet-${variant.name}
order: {paper: 9, beyond: 2}  # last in the paper's tables
estimator:
  _target_: dvl_deeponet.models.deeponet.DeepONet
  in_channels: ${variant.branch_dim}
  window: ${data.window}
  branch_channels: [32, 64, 64]
  kernel_size: 3
  p: 128
  trunk_hidden: [64, 128]     # trunk 1-64-128-128 (tanh), the last layer is z_t in R^p
  head_hidden: [128, 64]      # head 128-64-3 (SiLU)
loss:
  lambda_vel: 1.0             # eq. 34
  lambda_ls: 0.1
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 1.0e-3
  fused: true              # torch's fused CPU Adam, one kernel per tensor: ~20 % faster steps, equal to rounding
