# @package _global_
# The study (docs/study.md): FFNN vs PGNN (lambda = 50) in every data regime
# x scenario, 10 seeds, the paper's protocol. The _and_transfer scenarios train as flat / incline and
# are also tested on every trajectory of the other plane, so each gives a Table 1 and a Table 2 cell
# from one training; the _radius scenarios test on the largest circle radius (extrapolation).
# 4 regimes x 5 scenarios x 2 models x 10 seeds = 400 runs, in groups of 20 members.
#   python -m pgnn.train -m experiment=conditions hydra/launcher=ensemble
#   ... regime=smooth scenario=flat_and_transfer       (one slice; finished runs are skipped on a re-run)
#   ... protocol=budget                                (the fixed-budget protocol, its own sweep dir)
defaults:
  - override /lambda_schedule: constant
  - override /hydra: experiment

experiment_name: conditions_${protocol.name}

hydra:
  sweep:
    dir: ${paths.output_dir}/study/${experiment_name}   # fixed: re-running the command resumes the study
    subdir: regime=${regime.regime},scenario=${scenario.name},model=${model.name},seed=${seed}
  sweeper:
    params:
      regime: smooth,friction,fast,noisy
      scenario: flat_and_transfer,incline_and_transfer,all,flat_radius,incline_radius
      model: ffnn,pgnn
      seed: 0,1,2,3,4,5,6,7,8,9
