# @package _global_
# Paper Table 1: scenario x model x seed (18 runs) at the paper's protocol (Adam 1e-3,
# batch 16, early stopping with patience 20, constant lambda = 50).
#   python -m pgnn.train -m experiment=table1 [hydra/launcher=joblib]
defaults:
  - override /lambda_schedule: constant
  - override /hydra: experiment

experiment_name: table1

hydra:
  sweep:
    subdir: scenario=${scenario.name},model=${model.name},seed=${seed}
  sweeper:
    params:
      scenario: flat,incline,all
      model: ffnn,pgnn
      seed: 0,1,2
