# Trivial baseline: the training mean of qdd (pgnn/modules/baselines.py). No training loop;
# net, optimizer and loss are ffnn's, kept so the rest of the config composes, and unused.
defaults:
  - ffnn
  - _self_

name: constant
use_penalty: false
baseline: constant
