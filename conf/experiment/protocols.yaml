# @package _global_
# The paper's DVL-DeepONet rows under this project's protocol and the authors' released notebooks'
# (conf/protocol/authors.yaml), 5 seeds. Tables 4-6 (S1, scenarios I, II, III):
#   python -m dvl_deeponet.run -m experiment=protocols
# Table 8 (S2, S3; S1 is Table 4's row) and Fig. 5 (windows 4 to 20; 2 is Table 4's), the same study:
#   python -m dvl_deeponet.run -m experiment=protocols variant=I split=S2,S3
#   python -m dvl_deeponet.run -m experiment=protocols variant=I 'data.window=range(4,21,2)'
# The model is the protocol's (deeponet, deeponet_authors): this study sweeps no model.
study: protocols
members: ${seeds}  # a job trains a block of seeds: as one model where the estimator allows it (members.py)
hydra:
  sweeper:
    params:
      protocol: ours,authors
      variant: I,II,III
      seed: range(0,${seeds},${members})  # one job per block of `members` seeds (train.seed_block)
