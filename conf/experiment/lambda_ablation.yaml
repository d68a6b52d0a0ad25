# @package _global_
# The paper's open question: how does an adaptive lambda change the result? Schedules x
# the lambda they settle at x seeds on the flat and 45-degree planes (72 PGNN runs);
# `lambda_imp` is the constant value, the cold start's final value and the warm start's
# floor (warm starts at 500). Add the FFNN baselines with a table1 sweep for the report.
#   python -m pgnn.train -m experiment=lambda_ablation [hydra/launcher=joblib]
defaults:
  - override /model: pgnn
  - override /hydra: experiment

experiment_name: lambda_ablation

hydra:
  sweep:
    subdir: scenario=${scenario.name},lambda_schedule=${lambda_schedule.name},lambda_imp=${lambda_imp},seed=${seed}
  sweeper:
    params:
      scenario: flat,incline
      lambda_schedule: constant,warm,cold
      lambda_imp: 1,10,50,100
      seed: 0,1,2
