# @package _global_
# The paper's training protocol (5.2.3): early stopping on the validation MSE with patience 20,
# capped at trainer.max_epochs; the best-validation checkpoint (callbacks.model_checkpoint) is
# tested. On the default data such runs stop after 44-196 epochs (best epochs 23-175), so when
# a run ends depends on a noisy validation curve: see conf/protocol/budget.yaml.
#   python -m pgnn.train [protocol=paper]      (the default)
protocol:
  name: paper              # what results.json records as "protocol"

trainer:
  max_epochs: 1000         # cap; early stopping normally ends training first

callbacks:
  early_stopping:
    monitor: val/mse
    mode: min
    patience: 20           # paper
    min_delta: 0.0
