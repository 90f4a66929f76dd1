# DVL-DeepONet-II, DVL-only learning: four noisy beams, B_k in R^{W x 4}.
defaults:
  - /schema/variant@_here_   # the keys and their types (dvl_deeponet/schema.py)
  - _self_

name: II
use_imu: false
partial_beams: false
branch_dim: 4
