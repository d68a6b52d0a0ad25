# @package _global_
# The study, second edition (conf/experiment/second_edition.yaml, the same sweep dir): does the physics prior
# lower the data a model needs? FFNN, PGNN, residual and contact_force (exact prior) trained on 2, 5, 10 or 20 of
# the 54 non-test trajectories (data.train_trajectories; the 54 point is second_edition's run on the same plane),
# on excited data only: without it no model learns what the torque does (docs/study.md, pilot 2).
# 2 regimes x 2 scenarios x 4 sizes x 4 models x 10 seeds = 640 runs.
#   python -m pgnn.train -m experiment=second_edition_data_efficiency hydra/launcher=ensemble
defaults:
  - second_edition
  - _self_

hydra:
  sweeper:
    params:
      regime: smooth,friction
      excitation: dither
      scenario: flat,incline
      data.train_trajectories: 2,5,10,20
      model: ffnn,pgnn,residual,contact_force
