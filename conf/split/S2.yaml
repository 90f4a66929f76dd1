# Paper Table 7, split 2.
name: S2
train: [4, 5, 6, 7, 8, 9, 10, 11, 12]
val: [1, 13]
test: [2, 3]
