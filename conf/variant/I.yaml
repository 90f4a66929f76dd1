# DVL-DeepONet-I, noise-resilient estimation: IMU + four noisy beams, B_k in R^{W x 10}.
defaults:
  - /schema/variant@_here_   # the keys and their types (dvl_deeponet/schema.py)
  - _self_

name: I
use_imu: true
partial_beams: false
branch_dim: 10
