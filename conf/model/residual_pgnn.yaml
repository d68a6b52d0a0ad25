# The residual model with the paper's penalty: λ·L_IMP (Eq. 11) on its predictions, λ from lambda_schedule.
defaults:
  - residual
  - _self_

name: residual_pgnn
use_penalty: true
