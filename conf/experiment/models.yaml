# @package _global_
# The models beyond the constant penalty, on the study's planes (their FFNN and PGNN rows come from
# experiment=conditions): PGNN with the second-order constraint and the projected FFNN, 10 seeds;
# the adaptive schedule is a second command (a model and a schedule are two config groups):
#   python -m pgnn.train -m experiment=models hydra/launcher=ensemble
#   python -m pgnn.train -m experiment=models model=pgnn lambda_schedule=annealing hydra/launcher=ensemble
# Annealing is the adaptive schedule with the lower nMSE of the two (issue 13's 3 seeds: flat 0.001405
# vs ReLoBRaLo 0.002015, 45 degrees 0.00483 vs 0.009513). Other regimes: regime=friction,...
defaults:
  - override /lambda_schedule: constant
  - override /hydra: experiment

experiment_name: models_${protocol.name}

hydra:
  sweep:
    dir: ${paths.output_dir}/study/${experiment_name}   # fixed: re-running the command resumes the study
    subdir: regime=${regime.regime},scenario=${scenario.name},model=${model.name},second_order=${model.loss.second_order},lambda_schedule=${lambda_schedule.name},seed=${seed}
  sweeper:
    params:
      regime: smooth
      scenario: flat_and_transfer,incline_and_transfer
      model: pgnn_second_order,projected
      seed: 0,1,2,3,4,5,6,7,8,9
