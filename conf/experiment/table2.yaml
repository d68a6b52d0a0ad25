# @package _global_
# Paper Table 2: train on one plane, test on the other (12 runs), paper protocol.
#   python -m pgnn.train -m experiment=table2 [hydra/launcher=joblib]
defaults:
  - override /lambda_schedule: constant
  - override /hydra: experiment

experiment_name: table2

hydra:
  sweep:
    subdir: scenario=${scenario.name},model=${model.name},seed=${seed}
  sweeper:
    params:
      scenario: flat_to_incline,incline_to_flat
      model: ffnn,pgnn
      seed: 0,1,2
