# Out of distribution in radius, flat plane: train and validate on the circles of the smaller radii
# (5 and 6 cm, 40 trajectories), test on every circle of the largest (6.5 cm, 20 trajectories). The
# paper's test trajectories share the training radii, so its Table 1 measures interpolation only.
defaults:
  - /env@envs.flat_horizontal: flat_horizontal
  - _self_

name: flat_radius
train: [flat_horizontal]
test: [flat_horizontal]
holdout: largest_radius    # random (the default: data.test_fraction, fold data.split_seed) | largest_radius
