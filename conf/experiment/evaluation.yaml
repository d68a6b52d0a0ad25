# @package _global_
# Evaluation that can tell models apart: FFNN and PGNN on every scenario under both training
# protocols (conf/protocol: paper = early stopping with patience 20, budget = a fixed 200 epochs)
# on 5 folds of the trajectory split (data.split_seed 0-4: disjoint test sets of the trained-on
# envs), 3 training seeds each: 5 x 2 x 2 x 5 x 3 = 300 runs (50 groups of 6 members with
# hydra/launcher=ensemble). Trim with e.g. seed=0.
#   python -m pgnn.train -m experiment=evaluation [hydra/launcher=ensemble]
defaults:
  - override /lambda_schedule: constant
  - override /hydra: experiment

experiment_name: evaluation

hydra:
  sweep:
    subdir: scenario=${scenario.name},model=${model.name},protocol=${protocol.name},split_seed=${data.split_seed},seed=${seed}
  sweeper:
    params:
      scenario: flat,incline,all,flat_to_incline,incline_to_flat
      model: ffnn,pgnn
      protocol: paper,budget
      data.split_seed: 0,1,2,3,4
      seed: 0,1,2
