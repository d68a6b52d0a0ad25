# Run dirs named by scenario/model/seed; ${pgnn_run_id:} (time, pid, random) keeps two runs
# or sweeps started in the same second apart. The resolver is registered by pgnn.training (identity.py).
run:
  dir: ${paths.output_dir}/train/${scenario.name}/${model.name}/seed${seed}/${pgnn_run_id:}
sweep:
  dir: ${paths.output_dir}/multirun/${pgnn_run_id:}
  subdir: ${scenario.name}/${model.name}/${lambda_schedule.name}/seed${seed}_job${hydra.job.num}
