# python -m pgnn.sensitivity [the training command's overrides: experiment, regime, scenario, excitation, ...]
#                            [sensitivity.friction=[...]] [sensitivity.inertia=[...]] [sensitivity.noise=[...]]
# MuJoCo's own closed loop on the cell's test trajectories with physics wrong by a known amount
# (pgnn/sim/sensitivity.py): which model errors a cell tolerates before a rollout diverges.
# The cell is the training config's (its scenario's test envs, its data split); the model is unused.
defaults:
  - train
  - _self_

sensitivity:
  friction: [-1.0, -0.3, -0.1, -0.05, 0.05, 0.1, 0.3]   # relative error of the sliding friction coefficient
  inertia: [0.01, 0.1, 0.3]   # relative error of every link's mass, inertia and centre of mass (seeded)
  noise: [0.1, 0.3]           # white q̈ noise, std as a fraction of each joint's q̈ std in the data (seeded)
  seeds: [0, 1, 2]            # of the seeded perturbations
  trajectories: null          # the first N test trajectories of each test env; null: all

hydra:
  run:
    dir: ${paths.output_dir}/sensitivity/regime=${regime.regime},excitation=${excitation.name},scenario=${scenario.name}
