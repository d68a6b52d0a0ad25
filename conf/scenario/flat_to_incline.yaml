# Paper Table 2: train/validate on the flat plane, test on every trajectory of the 45 degree
# plane (none is seen in training, so none is held back).
defaults:
  - /env@envs.flat_horizontal: flat_horizontal
  - /env@envs.incline_horizontal: incline_horizontal
  - _self_

name: flat_to_incline
train: [flat_horizontal]
test: [incline_horizontal]
