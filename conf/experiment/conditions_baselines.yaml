# @package _global_
# The trivial baselines of the study (experiment=conditions): constant (training mean), linear (least
# squares) and rigid_body (MuJoCo without contact) in every regime x scenario. Nothing is trained and
# nothing depends on the seed, so one seed: 60 runs of a few seconds each.
#   python -m pgnn.train -m experiment=conditions_baselines
defaults:
  - override /hydra: experiment

experiment_name: conditions_baselines

hydra:
  sweep:
    dir: ${paths.output_dir}/study/${experiment_name}   # fixed: re-running the command resumes it
    subdir: regime=${regime.regime},scenario=${scenario.name},model=${model.name}
  sweeper:
    params:
      regime: smooth,friction,fast,noisy
      scenario: flat_and_transfer,incline_and_transfer,all,flat_radius,incline_radius
      model: constant,linear,rigid_body
      seed: 0
