# The study's 45 degree run (conf/experiment/conditions.yaml): trained and validated exactly as
# `incline`, tested on the 45 degree plane's held-out trajectories (scenario `incline`, Table 1)
# and on every trajectory of the flat plane (scenario `incline_to_flat`, Table 2).
defaults:
  - /env@envs.flat_horizontal: flat_horizontal
  - /env@envs.incline_horizontal: incline_horizontal
  - _self_

name: incline_and_transfer
train: [incline_horizontal]
test: [incline_horizontal, flat_horizontal]
cells:                     # report scenario -> [the test env it is scored on]
  incline: [incline_horizontal]
  incline_to_flat: [flat_horizontal]
