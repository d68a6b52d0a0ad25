# Out of distribution in radius, 45 degree plane: train and validate on the circles of 6.5, 7 and
# 7.5 cm (45 trajectories), test on every circle of 8 cm (15 trajectories).
defaults:
  - /env@envs.incline_horizontal: incline_horizontal
  - _self_

name: incline_radius
train: [incline_horizontal]
test: [incline_horizontal]
holdout: largest_radius    # random (the default) | largest_radius
