# lambda_IMP fixed for all epochs (paper: 50).
name: constant
_target_: pgnn.modules.lambda_rules.Constant
value: ${lambda_imp}
