# The residual model with the plane as a rigid wall below the training data's deepest penetration
# (not the paper's model): q̈ = q̈_prior + r, and on an in-contact state deeper than any training one
# the prediction moved (in the prior's mass-matrix metric: a force along the normal) to the nearest q̈
# whose normal tip acceleration pulls the tip back up to that depth as a critically damped
# spring-damper of natural frequency wall_hz would (pgnn/modules/wall.py). The wall never acts on the
# training data, so the optimiser steps are model=residual's; it acts where a rollout sinks deeper.
defaults:
  - residual
  - _self_

name: residual_wall
prior:
  wall_hz: 7.96             # ω = 1/(0.02 s): MuJoCo's default contact time constant (solref), critically damped
