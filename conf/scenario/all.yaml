# Paper scenario (3): (1) + (2) + flat plane with vertical circles (adds contact-free motion).
defaults:
  - /env@envs.flat_horizontal: flat_horizontal
  - /env@envs.incline_horizontal: incline_horizontal
  - /env@envs.flat_vertical: flat_vertical
  - _self_

name: all
train: [flat_horizontal, incline_horizontal, flat_vertical]
test: [flat_horizontal, incline_horizontal, flat_vertical]
