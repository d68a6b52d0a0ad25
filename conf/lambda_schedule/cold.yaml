# Cold start: lambda = 0 for off_epochs, then a linear ramp over ramp_epochs up to value.
name: cold
_target_: pgnn.callbacks.lambda_schedule.Cold
value: ${lambda_imp}
off_epochs: 10
ramp_epochs: 10
