"""A-KIT data: read, validate and cache the files (akit, csvfile, cache), fetch them (download), the ground truth
and the IMU's plausibility, an estimator's inputs without Lightning (inputs, batch, envelope) and the Lightning data
module of a split (datamodule)."""
