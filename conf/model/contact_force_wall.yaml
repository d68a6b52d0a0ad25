# The contact-force model with the plane as a rigid wall below the training data's deepest penetration
# (model=residual_wall's wall on model=contact_force's structure; pgnn/modules/wall.py).
defaults:
  - contact_force
  - _self_

name: contact_force_wall
prior:
  wall_hz: 7.96
