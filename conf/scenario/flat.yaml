# Paper scenario (1): flat plane, horizontal circles; train and test on the same env.
defaults:
  - /env@envs.flat_horizontal: flat_horizontal
  - _self_

name: flat
train: [flat_horizontal]   # trained and validated on (their non-test trajectories)
test: [flat_horizontal]    # tested on (their held-out test trajectories; all of them if not in train)
