# Warm start: lambda = max(floor, start * gamma^epoch), high early, decaying to a floor.
name: warm
_target_: pgnn.modules.lambda_rules.Warm
start: 500.0
floor: ${lambda_imp}
gamma: 0.9
