# @package model.physics
# Calibrated LS (conf/model/ls_calibrated.yaml) as the physics estimate of a residual model: eq. 44's scale and bias
# fitted on the training beams before training; serves I and II (four beams).
_target_: dvl_deeponet.models.least_squares.CalibratedLeastSquares
beam_angle_deg: ${data.beam_angle_deg}
azimuths_deg: ${data.azimuths_deg}
