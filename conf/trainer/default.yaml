_target_: lightning.pytorch.Trainer
max_epochs: 1000           # cap; early stopping (patience 20) normally ends training first
accelerator: auto
devices: 1
deterministic: true        # bitwise-repeatable on CPU for a given seed
num_sanity_val_steps: 0
log_every_n_steps: 50      # unused: metrics are logged as epoch aggregates
enable_model_summary: false
enable_progress_bar: true
default_root_dir: ${output_dir}
