# The sentences of the report's notes, by study: report/sentences.py fills in each {name} with str.format (a format
# spec such as {value:.3f} rounds). Each sentence is one line of the notes under a table; a folded block (>-) joins
# its lines with one space.

common:
  drift: >-
    Drift (% of distance): the horizontal dead-reckoning drift that the velocity error integrates to, |∫ R (v̂ − v) dt|
    with R the GT attitude, at the end of the scored epochs of each test trajectory, summed over the test
    trajectories and divided by the distance they travelled (GT horizontal speed integrated), × 100; mean ± std over
    seeds. '--': runs logged before the metric existed.
  ls_undefined: >-
    fewer than three beams at outage epochs: rank(H_p) < 3 (eq. 10), so LS (eq. 4) on the available beams has no
    unique solution
  mean_std: >-
    Mean ± std over seeds (std 0 when n = 1: the model-based estimators have one run); 'paper' columns: the published
    value, '--' where it has none.

setup:
  note: >-
    Setup: '{paper}' where the runs follow the paper's setup ({settings}) and this framework's protocol of {seeds}
    seeds per learned estimator, not stopped early; else how they depart.
  warning: >-
    **Not the paper's setup:** {flags} (Setup column): these runs do not repeat the paper's experiment, so their
    numbers do not test the paper's.

# The drift score and the validation pick (nav.py), in the loto and beyond notes.
nav:
  select:
    vrmse: the lowest mean validation VRMSE
    drift: the lowest mean validation drift ÷ LS
    both: >-
      the lowest mean validation VRMSE among the estimators whose mean validation drift (m) is at most that of
      full-beam LS on the same validation draws (val/nav/ls_drift_final_m of the same runs)
    calibrated: >-
      as both, among the estimators with a covariance whose mean validation 95.4 % coverage lies within 5 points
      of 95.4 %, each validation trajectory under the scale recalibrated on the others (val/coverage_95_held_out;
      a seed ensemble's mixture, fitted on none, its plain validation coverage)
  rule: >-
    The pick (select={rule}): {how}, means over the {over}; validation trajectories only, no test score enters it
    (select=vrmse|drift|both|calibrated in the report's config).
  no_pick:
    vrmse: no estimator has a validation VRMSE on every fold or split
    unscored: no estimator has a validation drift score on every fold or split (runs logged before it)
    drifts: no estimator drifts at most as far as full-beam LS on validation
    uncalibrated: no estimator has a covariance scored on validation on every fold or split
  chosen_drift: >-
    ; its mean validation drift {ratio:.2f} × LS ({metres:.1f} m, LS {ls_metres:.1f} m)
  drift_score: >-
    Drift ÷ LS: the drift score (data.drift_draws redraws of the noise on every validation and test trajectory, the
    same seeds for every estimator): the final horizontal dead-reckoning drift |∫ R (v̂ − v) dt| of the estimate, mean
    over the draws, ÷ that of full-beam least squares on the same draws (test/nav/drift_ratio; {how}); Final drift
    (m): that mean final drift (test/nav/drift_final_m). A seed ensemble's comes from its members'
    drift_draws.csv.gz: the drift of their mean prediction (the drift is linear in v̂). Under variant III the
    reference is full-beam LS on the same draws (eq. 4 on all four noisy beams before the outage mask), so the drift
    ratio is defined there although LS as an estimator of the outage epochs is not. '--': runs logged before the
    drift score existed.
  front: >-
    Scenario {variant}, Pareto front of test VRMSE ÷ LS and drift ÷ LS (no estimator lower on both): {front}.
  pareto_figure: >-
    {figure}: per scenario, test VRMSE ÷ LS (x; under variant III, where LS is undefined, test/nav/vrmse ÷
    test/nav/ls_vrmse: against full-beam LS on the drift score's draws) against test drift ÷ LS (y), one point per
    estimator and seed ensemble ({centre}; whiskers: least to largest over the {over}); the step line is the Pareto
    front (the estimators no other is below on both), the dashed lines LS's 1.

beyond:
  ls_residual: "a residual on LS, which is undefined here: {ls_undefined}"
  vrmse: >-
    Test VRMSE (m/s): mean ± std over seeds (n runs; std 0 when n = 1: LS and the Kalman filter are model-based and
    run once, seed 0). ÷ LS = mean test VRMSE / test VRMSE of least squares of the same variant and split. Under
    variant III least squares is undefined ({ls_undefined}), so there is no ratio and the absolute VRMSE is what
    counts.
  ensemble: >-
    Ensemble (N): for every learned estimator with >= 2 seeds, the mean of the N members' v_pred per (trajectory, t)
    on identical rows (same trajectory, t, v_true in every member), scored with the same VRMSE (sqrt of the mean
    squared vector-error norm), on test and on validation (each member's kept checkpoint). One value per split: no
    std.
  drift: >-
    {drift_note} Drift % per split: of that split's test trajectories, one noise draw; not computed for ensembles
    (--).
  drift_score_over: per split the mean over its test trajectories, mean ± std over seeds
  drift_score: >-
    {drift_score} Worst drift ÷ LS: the highest ratio of one test trajectory (test/nav/drift_ratio_worst, mean over
    seeds) over the splits, and its split; Final drift (m): mean over the splits.
  worse_kf: >-
    Worse than KF: on how many of the test trajectories of all splits (two per split) the estimator's mean test VRMSE
    over seeds (test/T<i>/vrmse; an ensemble's from its mean v_pred on that trajectory) exceeds the Kalman filter's,
    and which; '--' for the filter itself.
  validation: >-
    Validation VRMSE (m/s): val/vrmse at the checkpoint each learned run kept (the minimum over its epochs), the
    single value of a model-based run (the Kalman filter tunes its process noise on these same validation
    trajectories) and an ensemble's from its members' validation predictions. Val drift ÷ LS and Val drift m (LS m):
    the drift score on the validation trajectories (val/nav/drift_ratio; val/nav/drift_final_m beside
    val/nav/ls_drift_final_m, full-beam LS on the same draws), means over the splits. Model selection uses only these
    numbers. {rule}
  coverage: >-
    These runs cover {splits}: 'every split' means these, not S1, S2, S3.
  scenario: >-
    Scenario {variant}, target {target} on every split: {met} {pick}
  met_by: "met by {estimators}."
  met_by_none: met by no estimator.
  no_pick: >-
    No pick on validation (select={rule}): {why}.
  chosen: >-
    Chosen on validation: {estimator} (mean validation VRMSE over the splits {val_vrmse:.3f}){val_drift}; its test
    VRMSE: {tests}; test trajectories where it is worse than KF: {worse}; target met on every split:
    {verdict}{test_drift}.
  chosen_test_drift: >-
    ; its test drift ÷ LS: {drifts}
  targets: >-
    Reading the rows that meet a target off the test columns checks the targets; it is not model selection:
    picking the best row after seeing the test numbers fits the test set. The estimator 'chosen on validation' is the
    honest pick, made from validation numbers alone.

loto:
  folds: >-
    Leave-one-trajectory-out: fold Li tests on trajectory i, selects (checkpoint epoch, the Kalman filter's process
    noise) on the two trajectories before it, cyclically, and trains on the other ten (conf/split/loto.yaml). Ti: the
    test VRMSE (m/s) of fold Li, mean ± std over seeds (the value alone for one run: LS and the Kalman filter are
    model-based and run once, seed 0).
  means: >-
    LOTO mean: the mean over the held-out trajectories of those means; ÷ LS: its ratio to the LOTO mean of least
    squares of the same scenario (undefined under variant III: {ls_undefined}). Worst: the trajectory with the
    highest VRMSE. Worse than KF / LS: on how many trajectories the mean VRMSE is above that of the Kalman filter /
    LS of the same scenario and fold.
  ensemble: >-
    Ensemble (N): per fold, the mean of the N seeds' v_pred, scored with the same VRMSE on test and on validation
    (each member's kept checkpoint); one value per fold, no spread; its drift score from the same members' drift
    draws, its Drift (% of distance) of one noise draw not computed (--).
  drift_score_over: mean over the folds of the mean over seeds
  drift_score: >-
    {drift_score} Worst drift ÷ LS: the held-out trajectory with the highest ratio.
  drift: >-
    {drift_column}: test/drift_pct (the horizontal dead-reckoning drift as % of the distance travelled), mean over
    the folds; '--' for runs logged before it existed. {drift_half}: on how many trajectories the mean drift is at
    most {target} × that of LS on the same trajectory (the drift target asks for all).
  coverage: >-
    These runs cover the folds {folds}: means and counts are over these, not all 13 trajectories.
  no_pick: >-
    Scenario {variant}: no pick on validation (select={rule}): {why}.
  validation: >-
    Validation VRMSE: val/vrmse at the checkpoint each run kept (a model-based run's single value). Val drift ÷ LS
    and Val drift m (LS m): the drift score on the validation trajectories (val/nav/drift_ratio;
    val/nav/drift_final_m beside val/nav/ls_drift_final_m, full-beam LS on the same draws), means over the folds.
    {rule}
  chosen: >-
    Scenario {variant}, chosen on validation: {estimator} (mean validation VRMSE over the folds
    {val_vrmse:.3f}){val_drift}; its LOTO test mean {vrmse:.3f}{ratio}; {worse}worst T{worst}
    ({worst_vrmse:.3f}){test_drift}.
  chosen_than: "than {reference} on {count}"
  chosen_worse: "worse {comparisons} trajectories; "
  chosen_test_drift: >-
    ; its test drift {ratio:.2f} × LS (worst T{worst} {worst_ratio:.2f})

comparison:
  gain: VRMSE Gain (%) = (row − DVL-DeepONet) / row × 100, from the VRMSE means.
  elc_row: the paper's single ELC row is set beside both assumptions

window_ablation:
  change: vs W=2 (%) = (VRMSE(W=2) − VRMSE(W)) / VRMSE(W=2) × 100, from the means.
  measured: >-
    Measured: best W = {window} at {vrmse:.3f} m/s ({improvement} % better than W = 2). Paper: best W = {paper_window}
    at {paper_vrmse:.3f} m/s, {paper_improvement:.0f} % better than W = 2 at {paper_w2:.3f} m/s.

cross_validation:
  improvement: Improvement over LS (%) = (LS − row) / LS × 100 from the test VRMSE means of the same split.

protocols:
  protocols: >-
    Mean ± std over seeds (n runs); the authors' protocol is conf/protocol/authors.yaml (docs/design.md, 'Two
    protocols'). Table 8's improvement per seed against the LS run of the same split.
  rescored: >-
    Table 6's two rows score the same trained weights on two test sets: the run's own, and the other one rebuilt by
    experiments/rescore.py (metrics rescore/*).
  settings: "Settings that differ: {settings}."
