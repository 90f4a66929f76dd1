# Paper Table 7, split 3.
name: S3
train: [1, 2, 3, 4, 5, 6, 11, 12, 13]
val: [7, 8]
test: [9, 10]
