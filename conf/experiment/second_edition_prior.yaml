# @package _global_
# The study, second edition (conf/experiment/second_edition.yaml, the same sweep dir): the models on the
# rigid-body prior (docs/models.md), each at prior errors 0, 0.1 and 0.3 (model.prior.error).
# residual and contact_force each without and with the paper's penalty (_pgnn), and residual with the wall
# (residual_wall: the same training as residual, rolled out with the plane rigid below the data).
# 4 regimes x 2 excitations x 5 scenarios x 5 models x 3 errors x 10 seeds = 6,000 runs.
#   python -m pgnn.train -m experiment=second_edition_prior hydra/launcher=ensemble
defaults:
  - second_edition
  - _self_

hydra:
  sweeper:
    params:
      model: residual,residual_pgnn,residual_wall,contact_force,contact_force_pgnn
      model.prior.error: 0,0.1,0.3
