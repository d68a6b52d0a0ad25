# Cold start: lambda = 0 for off_epochs, then a linear ramp over ramp_epochs up to value.
name: cold
_target_: pgnn.modules.lambda_rules.Cold
value: ${lambda_imp}
off_epochs: 10
ramp_epochs: 10
