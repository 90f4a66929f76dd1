# @package _global_
# MissBeamNet (Yona & Klein 2024), variant III: an LSTM over the measured beams and masks of the window
# regresses the missing beams, LS (eq. 4) gives the velocity; trained on the missing beams only.
data:
  window: 6                  # the authors' window; wins over data/akit.yaml, a command-line data.window= still wins
model:
  name: missbeamnet
  display: MissBeamNet
  order: {paper: 7}
  estimator:
    _target_: dvl_deeponet.models.missbeamnet.MissBeamNet
    window: ${data.window}
    hidden_size: 500         # LSTM of github.com/ansfl/MissBeamNet: hidden 500, one layer
    num_layers: 1
    bottleneck: 7            # flattened LSTM outputs -> 7 (LeakyReLU) -> concat current beams -> 4 beams
    dropout: 0.25
    beam_scale: 1.0          # fixed input scale in m/s (inputs / scale, outputs * scale); no data statistics
    beam_angle_deg: ${data.beam_angle_deg}
    azimuths_deg: ${data.azimuths_deg}
  optimizer:
    _target_: torch.optim.Adam
    _partial_: true
    lr: 1.0e-3
    fused: true            # torch's fused CPU Adam, one kernel per tensor: ~20 % faster steps, equal to rounding
