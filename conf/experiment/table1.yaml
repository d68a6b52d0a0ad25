# @package _global_
# Paper Table 1: scenario x model x seed (60 runs: 10 seeds, where the paper reports one number
# per cell) at the paper's protocol (Adam 1e-3, batch 16, early stopping with patience 20,
# constant lambda = 50). The paper's 3-seed size: seed=0,1,2 (18 runs).
#   python -m pgnn.train -m experiment=table1 hydra/launcher=ensemble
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
      seed: 0,1,2,3,4,5,6,7,8,9
