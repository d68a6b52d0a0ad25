# @package _global_
# Paper Table 2: train on one plane, test on every trajectory of the other (40 runs: 10 seeds;
# seed=0,1,2 for the 12 of a 3-seed reproduction), paper protocol.
#   python -m pgnn.train -m experiment=table2 hydra/launcher=ensemble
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
      seed: 0,1,2,3,4,5,6,7,8,9
