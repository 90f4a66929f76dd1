# Leave-one-trajectory-out fold `fold` (1..13; experiment=loto sweeps all 13): test on trajectory `fold`, select
# on the two trajectories before it, cyclically, train on the other ten (the paper's 9 / 2 / 2 with one test
# trajectory fewer). The paper's Table 7 places validation the same way: just before the test trajectories,
# wrapping around (S1 test 4,5 val 2,3; S2 test 2,3 val 13,1; S3 test 9,10 val 7,8), so L4, L2 and L9 validate
# on S1's, S2's and S3's validation pairs. Every trajectory validates exactly two folds and trains ten.
# The lists come from the `loto` resolver (conf/__init__.py); the logged config holds them resolved.
#   python -m dvl_deeponet.run split=loto split.fold=9
defaults:
  - /schema/split/loto@_here_
  - _self_

fold: 1
name: L${.fold}
train: ${loto:${.fold},train}
val: ${loto:${.fold},val}
test: ${loto:${.fold},test}
