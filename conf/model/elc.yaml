# @package _global_
# Extended loosely coupled (ELC) beam recovery (Cohen & Klein 2024), variant III, model-based: no training.
# Missing beams become virtual beams b_j . v_virt, then LS (eq. 4). Its options live at the top level,
#   python -m dvl_deeponet.run model=elc elc.assumption=last_velocity variant=III
elc:
  assumption: zero_sway      # zero_sway (v_virt: LS with v_y = 0 on the available beams) | last_velocity (v_hat_{k-1})
  clip: null                 # null, or [lo, hi] in m/s (scalars or 3-element per-axis lists) to bound the output
model:
  name: elc-${elc.assumption}
  assumptions:                 # the report's name and paper-table rank of each elc.assumption (none: ELC's own error)
    zero_sway: {display: ELC (zero sway), paper: 5}
    last_velocity: {display: ELC (last velocity), paper: 6}
  display: ${oc.select:model.assumptions.${elc.assumption}.display,${model.name}}
  order:
    paper: ${oc.select:model.assumptions.${elc.assumption}.paper,8}
  tags:
    clip: ${elc.clip}          # a run that clips says so in its tags
  estimator:
    _target_: dvl_deeponet.models.elc.ELC
    assumption: ${elc.assumption}
    clip: ${elc.clip}
    beam_angle_deg: ${data.beam_angle_deg}
    azimuths_deg: ${data.azimuths_deg}
