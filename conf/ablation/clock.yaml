# @package _global_
# The trunk reads each trajectory's own time (this project's), not the authors' global clock.
data:
  clock: local
model:
  tags: {ablation: clock}
