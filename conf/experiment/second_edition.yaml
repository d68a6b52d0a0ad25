# @package _global_
# The study, second edition (issue 26, docs/study.md "The study, second edition"): which model, trained on
# which data, can a controller use? Every regime x excitation x scenario, 10 seeds, the paper's protocol,
# every part in one fixed sweep dir (a re-run resumes; the report reads the parts together). This file: the
# learned models without a prior (FFNN, PGNN with the paper's lambda = 50); the others extend it.
# 4 regimes x 2 excitations x 5 scenarios x 2 models x 10 seeds = 800 runs.
#   python -m pgnn.train -m experiment=second_edition hydra/launcher=ensemble                   # 800 runs
#   python -m pgnn.train -m experiment=second_edition_prior hydra/launcher=ensemble             # 6,000 runs
#   python -m pgnn.train -m experiment=second_edition_baselines                                 # 80 runs
#   python -m pgnn.train -m experiment=second_edition_baselines model=rigid_body model.prior.error=0,0.1,0.3  # 120
#   python -m pgnn.train -m experiment=second_edition_data_efficiency hydra/launcher=ensemble   # 640 runs
#   python -m pgnn.rollouts outputs/study/second_edition_paper --trajectories 6 --workers 2
#   python -m pgnn.report outputs/study/second_edition_paper --out docs/results
# ... regime=smooth excitation=dither scenario=flat_and_transfer   (a slice; finished runs are skipped)
defaults:
  - override /lambda_schedule: constant
  - override /hydra: experiment

experiment_name: second_edition_${protocol.name}

hydra:
  sweep:
    dir: ${paths.output_dir}/study/${experiment_name}   # fixed: re-running a command resumes it
    subdir: regime=${regime.regime},excitation=${excitation.name},scenario=${scenario.name},train_trajectories=${data.train_trajectories},model=${model.name},prior_error=${oc.select:model.prior.error,none},seed=${seed}
  sweeper:
    params:
      regime: smooth,friction,fast,noisy
      excitation: none,dither
      scenario: flat_and_transfer,incline_and_transfer,all,flat_radius,incline_radius
      model: ffnn,pgnn
      seed: 0,1,2,3,4,5,6,7,8,9
