# DVL-DeepONet in residual form on least squares: v_hat = v_LS + DeepONet(B_k, tau_k) (variants I and II).
defaults:
  - deeponet
  - _self_

name: deeponet-ls
display: DeepONet on LS (residual)
order: {paper: 8, beyond: 5}
physics:
  _target_: dvl_deeponet.models.least_squares.LeastSquares
  beam_angle_deg: ${data.beam_angle_deg}
  azimuths_deg: ${data.azimuths_deg}
