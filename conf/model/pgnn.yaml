# PGNNFDIC (paper 5.1): the FFNN plus lambda * L_IMP (Eq. 11); lambda from lambda_schedule.
defaults:
  - ffnn
  - _self_

name: pgnn
use_penalty: true
