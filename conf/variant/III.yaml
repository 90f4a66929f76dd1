# DVL-DeepONet-III, beam recovery: IMU + partial beams (1-2 beams removed every second epoch), R^{W x 10}.
defaults:
  - /schema/variant@_here_   # the keys and their types (dvl_deeponet/schema.py)
  - _self_

name: III
use_imu: true
partial_beams: true
branch_dim: 10
