# The FFNN with its prediction projected onto the constraint in the forward pass (trained end to
# end): in-contact predictions with uᵀJ_c q̈ (+ uᵀJ̇_c q̇ with loss.second_order) below 0 are moved to
# the closest acceleration satisfying it, in the robot's mass-matrix metric (Gauss's principle of
# least constraint): q̈* = q̈ + M⁻¹a · relu(margin − aᵀq̈ − c) / (aᵀM⁻¹a), a = J_cᵀu, margin 1e-3 m/s²
# (pgnn/modules/losses.py: project_onto_contact). Not the paper's model; reported under its own name.
defaults:
  - ffnn
  - _self_

name: projected
use_penalty: false         # the projection enforces the constraint; model.use_penalty=true adds λ·L_IMP as well
projection:
  metric: mass             # mass (M⁻¹J_cᵀu, recorded with the data) | euclidean (J_cᵀu: M = I)
  warm_start_epochs: 0     # HardNet's warm start: the first N epochs train without the projection
