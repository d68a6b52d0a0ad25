# @package _global_
# The study, second edition (conf/experiment/second_edition.yaml, the same sweep dir): the trivial baselines
# without a prior, constant (training mean) and linear (least squares), in every regime x excitation x scenario.
# Nothing is trained and nothing depends on the seed: one seed, 80 runs of a few seconds each. rigid_body (MuJoCo
# without contact) at every prior error, 120 more:
#   python -m pgnn.train -m experiment=second_edition_baselines
#   python -m pgnn.train -m experiment=second_edition_baselines model=rigid_body model.prior.error=0,0.1,0.3
defaults:
  - second_edition
  - _self_

hydra:
  sweeper:
    params:
      model: constant,linear
      seed: 0
