# @package _global_
# How much the trajectory split moves the result: folds 1-4 of the split (data.split_seed; disjoint
# test sets; fold 0 is experiment=conditions' runs) for FFNN and PGNN on both planes (each also scored on
# the other plane), 2 seeds per fold: 4 x 2 x 2 x 2 = 32 runs. The report's "Folds" table puts each
# fold's mean beside fold 0's.
#   python -m pgnn.train -m experiment=folds hydra/launcher=ensemble
defaults:
  - override /lambda_schedule: constant
  - override /hydra: experiment

experiment_name: folds_${protocol.name}

hydra:
  sweep:
    dir: ${paths.output_dir}/study/${experiment_name}   # fixed: re-running the command resumes it
    subdir: regime=${regime.regime},scenario=${scenario.name},model=${model.name},split_seed=${data.split_seed},seed=${seed}
  sweeper:
    params:
      regime: smooth
      scenario: flat_and_transfer,incline_and_transfer
      model: ffnn,pgnn
      data.split_seed: 1,2,3,4
      seed: 0,1
