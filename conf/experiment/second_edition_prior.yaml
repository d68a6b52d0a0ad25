# @package _global_
# The study, second edition (conf/experiment/second_edition.yaml, the same sweep dir): the models on the
# rigid-body prior (docs/models.md), each at prior errors 0, 0.1 and 0.3 (model.prior.error).
# residual and contact_force each without and with the paper's penalty (_pgnn).
# 4 regimes x 2 excitations x 5 scenarios x 4 models x 3 errors x 10 seeds = 4,800 runs.
#   python -m pgnn.train -m experiment=second_edition_prior hydra/launcher=ensemble
defaults:
  - second_edition
  - _self_

hydra:
  sweeper:
    params:
      model: residual,residual_pgnn,contact_force,contact_force_pgnn
      model.prior.error: 0,0.1,0.3
