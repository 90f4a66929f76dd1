# The A-KIT AUV data set (13 trajectories) and the paper's synthetic beam errors (section 4.1).
defaults:
  - /schema/data/akit@_here_   # the keys and their types (dvl_deeponet/schema.py)
  - _self_

_target_: dvl_deeponet.data.datamodule.AkitDataModule
root: ${oc.env:DVL_DEEPONET_DATA,null}   # null: a per-user cache folder, downloaded when missing
split: ${split}
window: 2                    # W, epochs of history in the branch input (Table 2)
use_imu: ${variant.use_imu}
partial_beams: ${variant.partial_beams}
eval_from: 19                # every estimator is scored on epochs k >= eval_from (W up to 20 and LS alike)
batch_size: 128              # Table 2
eval_batch_size: 4096
noise:
  scale: 0.007               # s_DVL, scale-factor error
  bias: 0.001                # b_DVL, m/s on every beam
  sigma: 0.042               # sigma_DVL, m/s white noise per beam
  seed: 0                    # noise and outages of trajectory i come from a generator seeded by (seed, i)
  resample_train: false      # true: fresh training noise every epoch (the test inputs never change)
outage:                      # variant III only: beams removed at every `every`-th epoch
  every: 2
  max_missing: 2             # 1..max_missing beams chosen at random
  subsets: [train, val, test]  # the trajectories that have outages (protocol=authors: none, its model drops beams)
attitude:                    # gravity-compensated IMU inputs (f_b + g_b); none: the IMU as recorded, as in the paper
  source: none               # none | ins (the navigation attitude: A-KIT GT roll, pitch) | ahrs (IMU only, causal)
  ahrs_time_constant_s: 10.0 # complementary filter: the gyro over shorter spans, the accelerometer tilt over longer
  align: true                # fit the IMU-to-body alignment (rotation, biases) on the training trajectories only
  transport: false           # also remove omega x v of the previous epoch's LS estimate from the IMU means u_k
  sync: false                # ins: sample the attitude at t + delta, delta per trajectory from its gyro z vs GT yaw
                             # rate (the INS/IMU clock offset: the A-KIT GT lags the IMU by up to ~1 s)
  rotation: null             # given C, or null: fitted on training (the checkpoint holds it, loading reuses it)
  bias: null
beam_angle_deg: 20.0         # Janus DVL, eq. 1
azimuths_deg: [45.0, 135.0, 225.0, 315.0]
clock: local                 # tau's time: since each trajectory's first epoch (local), or one clock through all 13
                             # trajectories in id order (global, the authors' notebooks: the trunk sees which one)
imu_interval: previous       # u_k over (t_{k-1}, t_k] (eq. 12); authors: [t_{k-1}, t_k), k = 0: [t_0, t_1)
chunk: 1                     # training mini-batches of runs of `chunk` consecutive epochs (module.lambda_drift needs > 1)
drift_draws: 5               # K redraws of eq. 44 on the validation and test trajectories that the drift score averages
cache_dir: null              # parse cache; null: a per-user cache folder
download: auto               # auto: download only into the default folder; true: also into data.root
download_base_url: https://raw.githubusercontent.com/ansfl/A-KIT
release: original            # A-KIT release to download: original | corrected
checks:                      # every trajectory read (CSV or parse cache) must pass these, else the run stops
  # Always checked too: the IMU and the GT cover the DVL span, the GT to within half a DVL interval (0.5 s,
  # akit.COVERAGE_SLACK_S): drift, distance and the ins attitude interpolate the GT at the DVL and IMU times.
  max_gap_s:                 # longest time between consecutive samples of a file, s (all 13 real trajectories: max)
    DVL: 1.5                 # 1.0025 s; one missing DVL epoch is a 2 s gap
    IMU: 0.05                # 0.0100005 s; a few dropped samples barely move the 100-sample means
    GT: 1.5                  # 1.0025 s
  ranges:                    # largest plausible |value| per column group, in the column's unit (real data: max)
    acc: 50.0                # m/s^2, ACC X/Y/Z (11.02: gravity on Z)
    gyro: 5.0                # rad/s, GYRO X/Y/Z (0.64)
    dvl_velocity: 10.0       # m/s, DVL X/Y/Z (2.78)
    gt_velocity: 10.0        # m/s, V North/East/Down (2.76)
    latitude: 1.5708         # rad, pi/2 (0.574; the original release heads it Longitude)
    longitude: 3.1416        # rad, pi (0.610)
    altitude: 1000.0         # m (35.0: the AUV stays within tens of metres of the surface)
    roll_pitch: 3.1416       # rad, pi (0.458)
    yaw: 6.2832              # rad, 2 pi: yaw is given in [0, 2 pi) (6.280)
  gravity:                   # the accelerometer's median |f| must be gravity: m/s^2, not g, cm/s^2, gravity removed
    tolerance: 1.0           # m/s^2 around 9.80665 (real trajectories: 9.796-9.799; every 10 s window within 0.158)
    min_span_s: 10.0         # s: IMU samples spanning less are not judged (1 s windows reach 8.76-10.85)
