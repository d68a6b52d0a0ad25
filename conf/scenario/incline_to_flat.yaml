# Paper Table 2: train/validate on the 45 degree plane, test on every trajectory of the flat
# plane (none is seen in training, so none is held back).
defaults:
  - /env@envs.flat_horizontal: flat_horizontal
  - /env@envs.incline_horizontal: incline_horizontal
  - _self_

name: incline_to_flat
train: [incline_horizontal]
test: [flat_horizontal]
