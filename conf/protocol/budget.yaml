# @package _global_
# A fixed epoch budget: every run trains exactly trainer.max_epochs epochs (no early stopping),
# and the best-validation checkpoint (callbacks.model_checkpoint, val/mse) is tested. All models
# of a scenario then get the same number of optimiser steps, so a difference between them is not
# a difference in when early stopping happened to fire. 200 epochs is more than any paper-protocol
# run took on the default data (44-196 epochs, best epochs 23-175); change it with
# trainer.max_epochs=N.
#   python -m pgnn.train protocol=budget [trainer.max_epochs=300]
#   python -m pgnn.train -m protocol=paper,budget
protocol:
  name: budget             # what results.json records as "protocol"

trainer:
  max_epochs: 200          # the budget

callbacks:
  early_stopping: null
