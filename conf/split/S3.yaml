# Paper Table 7, split 3.
defaults:
  - /schema/split/list@_here_   # the keys and their types (dvl_deeponet/schema.py)
  - _self_

name: S3
train: [1, 2, 3, 4, 5, 6, 11, 12, 13]
val: [7, 8]
test: [9, 10]
