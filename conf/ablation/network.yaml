# @package _global_
# II: the network of I and III (BatchNorm, three convolutions flattened, latent 128, dropout 0.1).
model:
  networks:
    II: {branch_channels: [32, 64, 64], batch_norm: true, pool: false, p: 128, dropout: 0.1}
  tags: {ablation: network}
