# DVL-DeepONet as the authors' released notebooks build it (ansfl/DVL-DeepONet, code/main_DVL-DeepONet*.ipynb),
# chosen by protocol=authors (conf/protocol/authors.yaml); every switch is an option of
# dvl_deeponet.models.deeponet_authors.AuthorsDeepONet, so an ablation turns one off: model.estimator.<switch>=...
name: deeponet_authors
display: DVL-DeepONet-${variant.name} (authors)
order: {paper: 10, beyond: 3}
# The notebooks' networks: I and III the same (86,563 and, with eleven branches, 450,403 parameters); II another
# design (54,979): no BatchNorm, a branch pooled over time, latent 32, dropout 0.05, lr 1e-4, 50 epochs.
networks:
  I: {branch_channels: [32, 64, 64], batch_norm: true, pool: false, p: 128, dropout: 0.1, lr: 1.0e-3, max_epochs: 100}
  II: {branch_channels: [64, 128], batch_norm: false, pool: true, p: 32, dropout: 0.05, lr: 1.0e-4, max_epochs: 50}
  III: {branch_channels: [32, 64, 64], batch_norm: true, pool: false, p: 128, dropout: 0.1, lr: 1.0e-3, max_epochs: 100}
estimator:
  _target_: dvl_deeponet.models.deeponet_authors.AuthorsDeepONet
  in_channels: ${variant.branch_dim}
  window: ${data.window}
  branch_channels: ${model.networks.${variant.name}.branch_channels}
  kernel_size: 3
  p: ${model.networks.${variant.name}.p}
  trunk_hidden: [64, 128]     # trunk 1-64-128-p (tanh on every layer)
  head_hidden: [128, 64]      # head LayerNorm(p), p-128 (SiLU, dropout), 128-64 (SiLU), 64-3
  batch_norm: ${model.networks.${variant.name}.batch_norm}
  silu: true
  pool: ${model.networks.${variant.name}.pool}
  head_norm: true
  dropout: ${model.networks.${variant.name}.dropout}
  pattern_branches: ${variant.partial_beams}   # III: one branch per missing-beam pattern (eleven)
  corrupt_p: ${oc.select:model.corruption.${variant.name},0.0}
  normalized_target: true     # the head outputs the standardized velocity; loss: MSE there + lambda_ls beam MSE
  lambda_ls: 0.1
  beam_angle_deg: ${data.beam_angle_deg}
  azimuths_deg: ${data.azimuths_deg}
corruption: {III: 0.6}        # III: a training window loses 1 or 2 beams with this probability
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: ${model.networks.${variant.name}.lr}
  weight_decay: 1.0e-5
