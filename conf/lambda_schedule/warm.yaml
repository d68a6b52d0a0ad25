# Warm start: lambda = max(floor, start * gamma^epoch), high early, decaying to a floor.
name: warm
_target_: pgnn.callbacks.lambda_schedule.Warm
start: 500.0
floor: 50.0
gamma: 0.9
