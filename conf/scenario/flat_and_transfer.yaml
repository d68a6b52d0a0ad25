# The study's flat-plane run (conf/experiment/conditions.yaml): trained and validated exactly as
# `flat`, then tested on flat's held-out trajectories and on every trajectory of the 45 degree
# plane. One training thus gives two cells, which `cells` names: its flat_horizontal scores are
# scenario `flat` (paper Table 1) and its incline_horizontal scores are scenario `flat_to_incline`
# (Table 2), as pgnn.report reads them.
defaults:
  - /env@envs.flat_horizontal: flat_horizontal
  - /env@envs.incline_horizontal: incline_horizontal
  - _self_

name: flat_and_transfer
train: [flat_horizontal]
test: [flat_horizontal, incline_horizontal]
cells:                     # report scenario -> [the test env it is scored on]
  flat: [flat_horizontal]
  flat_to_incline: [incline_horizontal]
