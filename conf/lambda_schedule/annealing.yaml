# Learning-rate annealing (Wang, Teng & Perdikaris 2021): every update_every optimiser steps,
# λ ← (1 − alpha) λ + alpha · max|∇L_MSE| / mean|∇L_IMP| on that minibatch, from start
# (pgnn/modules/lambda_rules.py: Annealing). Adaptive: λ is the run's own state.
name: annealing
_target_: pgnn.modules.lambda_rules.Annealing
start: ${lambda_imp}
alpha: 0.1          # paper
update_every: 100   # optimiser steps between updates (two extra backward passes each)
