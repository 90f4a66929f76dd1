# Paper Table 7, split 1 (the primary split of Tables 4-6).
defaults:
  - /schema/split/list@_here_   # the keys and their types (dvl_deeponet/schema.py)
  - _self_

name: S1
train: [1, 6, 7, 8, 9, 10, 11, 12, 13]
val: [2, 3]
test: [4, 5]
