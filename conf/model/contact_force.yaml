# Contact-force model on the rigid-body prior (not the paper's model):
#   q̈ = q̈_prior + φ · M⁻¹J_cᵀ (u f_n + T f_t),
# the network (3 outputs) setting the contact force: f_n ≥ 0 by construction (the plane can only
# push), |f_t| ≤ μ f_n with μ learned (the friction cone); in free motion (φ = 0) the prior alone
# (pgnn/modules/structure.py). MSE only; model.use_penalty=true adds the paper's penalty.
defaults:
  - residual
  - _self_

name: contact_force
structure: contact_force
net:
  out_dim: 3               # the contact force: normal, and two tangential components
