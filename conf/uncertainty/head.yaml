# @package model
# A variance head beside a learned estimator (dvl_deeponet/models/variance.py): a diagonal covariance from the
# window's branch rows and the current beam mask, trained by the Gaussian NLL of the detached estimate, so the point
# estimate is the one trained without it. Recalibrated on the validation trajectories like every covariance.
#   python -m dvl_deeponet.run model=cnn_kf_aug uncertainty=head
variance:
  _target_: dvl_deeponet.models.variance.VarianceHead
  in_channels: ${variant.branch_dim}
  window: ${data.window}
  hidden: [64, 64]
  initial_std: 0.05          # m/s: the head's standard deviation at initialization
tags:
  uncertainty: head
