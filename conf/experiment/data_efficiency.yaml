# @package _global_
# Data efficiency: train on 2, 5, 10 or 20 of the 54 non-test trajectories (nested subsets, the same
# 6 test trajectories; data.train_trajectories), FFNN vs PGNN vs projected, 10 seeds. The 54-trajectory
# point is experiment=conditions' run on the same plane (flat/incline_and_transfer: the same split).
# 2 scenarios x 4 sizes x 3 models x 10 seeds = 240 runs.
#   python -m pgnn.train -m experiment=data_efficiency hydra/launcher=ensemble [regime=friction]
#   python -m pgnn.train -m experiment=data_efficiency model=constant seed=0     (the reference: 8 runs)
defaults:
  - override /lambda_schedule: constant
  - override /hydra: experiment

experiment_name: data_efficiency_${protocol.name}

hydra:
  sweep:
    dir: ${paths.output_dir}/study/${experiment_name}   # fixed: re-running the command resumes the study
    subdir: regime=${regime.regime},scenario=${scenario.name},train_trajectories=${data.train_trajectories},model=${model.name},seed=${seed}
  sweeper:
    params:
      regime: smooth
      scenario: flat,incline
      data.train_trajectories: 2,5,10,20
      model: ffnn,pgnn,projected
      seed: 0,1,2,3,4,5,6,7,8,9
