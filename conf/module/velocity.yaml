# The LightningModule that trains and selects every trained estimator (dvl_deeponet.training.module.VelocityModule):
# loss lambda_vel L_vel + lambda_LS L_LS (eq. 34) with the model's weights and optimizer,
# the beam matrix of the data's DVL geometry (eq. 1).
_target_: dvl_deeponet.training.module.VelocityModule
lambda_vel: ${oc.select:model.loss.lambda_vel,1.0}
lambda_ls: ${oc.select:model.loss.lambda_ls,0.1}
optimizer: ${oc.select:model.optimizer,null}   # null: a model-based estimator, nothing to optimize
beam_angle_deg: ${data.beam_angle_deg}
azimuths_deg: ${data.azimuths_deg}
gradient_clip_norm: null   # e.g. 5.0: each mini-batch's gradients clipped to this global norm (protocol=authors)
lr_scheduler: null         # e.g. ReduceLROnPlateau (_partial_), stepped on val/loss after each validation epoch
lambda_drift: ${oc.select:model.loss.lambda_drift,0.0}  # > 0: + lambda_d L_d, the displacement error over runs of
                                                       # data.chunk consecutive epochs (module.displacement_loss)
drift_chunk: ${data.chunk}
