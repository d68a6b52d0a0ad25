# What each run does at the end of an epoch. Every member of a group (a single run is a group of
# one) has its own early stopping, checkpoints, figure and log lines: pgnn.callbacks.members.
early_stopping:            # null: train to trainer.max_epochs
  monitor: val/mse         # val/mse | val/l_imp | val/violation_rate
  mode: min
  patience: 20             # paper
  min_delta: 0.0           # an improvement is a value below best - min_delta
model_checkpoint:          # null: no checkpoints, and the final weights are tested
  dirpath: ${output_dir}/checkpoints
  filename: best-{epoch:03d}   # the best epoch's weights (one file, replaced when val improves)
  monitor: val/mse
  mode: min
  save_last: true          # last.ckpt every epoch: resume=<run dir>/checkpoints/last.ckpt
test_figure:               # predicted against true q̈ on the first test trajectory; null: none
  filename: test_trajectory.png
progress_log: {}           # one line per epoch: metrics, time per epoch, remaining time (also in train.log); null: none
# Any other entry with a _target_ is instantiated as a Lightning callback of the process that
# trains the group (shared by its members).
