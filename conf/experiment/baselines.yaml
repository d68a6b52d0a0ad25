# @package _global_
# The trivial baselines of every table: constant (training mean), linear (least squares),
# rigid_body (MuJoCo without contact) on the Table 1 and Table 2 scenarios. Nothing is trained
# and nothing depends on the seed, so one seed: 15 runs of a few seconds each.
#   python -m pgnn.train -m experiment=baselines
defaults:
  - override /hydra: experiment

experiment_name: baselines

hydra:
  sweep:
    subdir: scenario=${scenario.name},model=${model.name},seed=${seed}
  sweeper:
    params:
      scenario: flat,incline,all,flat_to_incline,incline_to_flat
      model: constant,linear,rigid_body
      seed: 0
