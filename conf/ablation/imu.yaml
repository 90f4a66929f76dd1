# @package _global_
# The IMU mean over (t_{k-1}, t_k] (eq. 12, this project's), not [t_{k-1}, t_k).
data:
  imu_interval: previous
model:
  tags: {ablation: imu}
