# Residual on the rigid-body prior (not the paper's model): q̈ = q̈_prior(q, q̇, τ) + NN(q, q̇, τ, u, φ),
# q̈_prior the robot's contact-free forward dynamics (as model=rigid_body, with model.prior.error),
# the network trained on the residual scaled per joint (pgnn/modules/structure.py). MSE only;
# model=residual_pgnn adds the paper's penalty on its predictions.
defaults:
  - ffnn
  - _self_

name: residual
structure: residual        # pgnn/modules/structure.py: residual | contact_force; null (ffnn): a plain network
prior:
  error: 0.0               # relative error of every link's mass, inertia and centre of mass (pgnn/sim/prior.py)
  seed: 0                  # seeds that error: the same perturbed robot for every training seed
  wall_hz: null            # null: no wall; a frequency (Hz): the plane as a rigid wall below the data (pgnn/modules/wall.py)
