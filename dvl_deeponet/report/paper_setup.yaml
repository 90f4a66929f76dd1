# The setup the paper's numbers hold for, and this framework's seed protocol: a run that departs from it is
# flagged in the report's tables (their Setup column and a warning above them). tests/test_report.py checks
# the paper's values against its LaTeX.
#   param: the run's MLflow param (its resolved config, flattened with "/"); paper: the paper's value
#   only for: learned (estimators that train), models (model keys), variants; else every run
#   unit: the value is a count ("3 epochs"); name: else the value is shown as "name = value"
settings:
  epochs: {param: trainer/max_epochs, paper: 100, learned: true, unit: epoch, source: Table 2}
  # DVL-DeepONet's W, which Vanilla-CNN shares (its branch); the other baselines' windows are their authors'
  # (conf/model/*.yaml), the Kalman filter's its memory.
  window: {param: data/window, paper: 2, models: [deeponet, cnn], name: W, source: Table 2}
  noise_scale: {param: data/noise/scale, paper: 0.007, name: noise s, source: "eq. 44, section 4.1"}
  noise_bias: {param: data/noise/bias, paper: 0.001, name: noise b, source: "eq. 44, section 4.1"}
  noise_sigma: {param: data/noise/sigma, paper: 0.042, name: noise sigma, source: "eq. 44, section 4.1"}
  outage_every: {param: data/outage/every, paper: 2, variants: [III], name: outage every, source: section 4.6}
  outage_max_missing: {param: data/outage/max_missing, paper: 2, variants: [III], name: outage max_missing,
                       source: section 4.6}
# Not the paper's (it reports no spread): this framework's protocol, seeds 0-4 per learned estimator.
seeds: 5
# Trained for the paper's epochs, not stopped early: runs whose config has callbacks.early_stopping.
early_stopping: callbacks/early_stopping/_target_
