# lambda_IMP fixed for all epochs (paper: 50).
name: constant
_target_: pgnn.callbacks.lambda_schedule.Constant
value: ${lambda_imp}
