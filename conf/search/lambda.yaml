# @package _global_
# λ search with Optuna (hydra-optuna-sweeper, the `search` extra) on the VALIDATION MSE (what
# pgnn.train's main returns: the best epoch's val/mse), never the test set:
#   python -m pgnn.train -m +search=lambda [scenario=incline] [hydra.sweeper.n_trials=40]
# Each trial is one PGNN run; the test metrics of the chosen trial are in its results.json, and
# `python -m pgnn.report <sweep dir>` reports the trials like any sweep (by schedule and λ).
defaults:
  - override /hydra/sweeper: optuna
  - override /hydra/sweeper/sampler: tpe
  - override /model: pgnn

experiment_name: lambda_search

hydra:
  sweep:
    dir: ${paths.output_dir}/multirun/${experiment_name}/${pgnn_run_id:}
    subdir: trial${hydra.job.num},lambda_schedule=${lambda_schedule.name},lambda_imp=${lambda_imp}
  sweeper:
    direction: minimize
    study_name: lambda_search
    storage: null
    n_trials: 30
    n_jobs: 1               # trials per batch handed to the launcher (more with a parallel launcher)
    sampler:
      seed: 0               # the search itself is reproducible
    params:
      lambda_imp: tag(log, interval(0.1, 1000))
      lambda_schedule: choice(constant, warm, cold)
