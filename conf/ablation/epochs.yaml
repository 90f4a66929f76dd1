# @package _global_
# II: learning rate 1e-3 and 100 epochs (those of I, III and this project), not 1e-4 and 50.
model:
  networks:
    II: {lr: 1.0e-3, max_epochs: 100}
  tags: {ablation: epochs}
