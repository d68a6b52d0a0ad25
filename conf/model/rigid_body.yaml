# Physics baseline, no learning: MuJoCo's contact-free forward dynamics of the same robot,
# qdd = M(q)^-1 (tau + qfrc_passive - qfrc_bias) at the model's inputs, in each test env's scene
# (pgnn/sim/rigid_body.py). Matches the label in free motion, misses the contact force in contact.
# net, optimizer and loss are ffnn's, kept so the rest of the config composes, and unused.
defaults:
  - ffnn
  - _self_

name: rigid_body
use_penalty: false
baseline: rigid_body
prior:
  error: 0.0               # relative error of every link's mass, inertia and centre of mass (pgnn/sim/prior.py)
  seed: 0
