# Paper scenario (2): 45 degree plane, horizontal circles.
defaults:
  - /env@envs.incline_horizontal: incline_horizontal
  - _self_

name: incline
train: [incline_horizontal]
test: [incline_horizontal]
