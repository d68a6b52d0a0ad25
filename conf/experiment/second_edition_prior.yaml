# @package _global_
# The study, second edition (conf/experiment/second_edition.yaml, the same sweep dir): the models on the
# rigid-body prior (docs/models.md), each at prior errors 0, 0.1 and 0.3 (model.prior.error).
# 4 regimes x 2 excitations x 5 scenarios x 3 models x 3 errors x 10 seeds = 3,600 runs.
#   python -m pgnn.train -m experiment=second_edition_prior hydra/launcher=ensemble
defaults:
  - second_edition
  - _self_

hydra:
  sweeper:
    params:
      model: residual,residual_pgnn,contact_force
      model.prior.error: 0,0.1,0.3
