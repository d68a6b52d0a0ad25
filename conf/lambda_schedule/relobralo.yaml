# ReLoBRaLo (Bischof & Kraus 2021): relative loss balancing with random lookback, updated every
# step; loss = w_MSE · L_MSE + start · w_IMP · L_IMP (pgnn/modules/lambda_rules.py: ReLoBRaLo). Defaults of the
# authors' code. Adaptive: λ and the weights are the run's own state.
name: relobralo
_target_: pgnn.modules.lambda_rules.ReLoBRaLo
start: ${lambda_imp}
alpha: 0.999        # weight of the history against the last step's balance
temperature: 0.1    # softmax temperature T
expected_rho: 0.99  # E[ρ]: probability of keeping the history rather than looking back to L(0)
