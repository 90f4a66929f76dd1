# Paper Table 7, split 2.
defaults:
  - /schema/split/list@_here_   # the keys and their types (dvl_deeponet/schema.py)
  - _self_

name: S2
train: [4, 5, 6, 7, 8, 9, 10, 11, 12]
val: [1, 13]
test: [2, 3]
