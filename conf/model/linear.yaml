# Trivial baseline: least squares of qdd on the 25 standardised inputs plus a bias, float64,
# minimum-norm where the design is rank-deficient (pgnn/modules/baselines.py). No training loop;
# net, optimizer and loss are ffnn's, kept so the rest of the config composes, and unused.
defaults:
  - ffnn
  - _self_

name: linear
use_penalty: false
baseline: linear
