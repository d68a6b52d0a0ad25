# python -m pgnn.train [scenario=flat|incline|all|flat_to_incline|incline_to_flat]
#                      [regime=smooth|friction|fast|noisy]
#                      [model=pgnn|ffnn] [lambda_schedule=constant|warm|cold] [seed=N]
#                      [protocol=paper|budget] [data.split_seed=FOLD] [-m ...]
defaults:
  - scenario: flat
  - regime: smooth         # merged onto every scenario env; scenario.envs.<env>.* overrides win over it
  - excitation: none       # none|dither: every scenario env's `excitation` node (conf/excitation/)
  - model: pgnn
  - lambda_schedule: constant
  - data: default
  - trainer: default
  - callbacks: default
  - protocol: paper        # when training stops: paper (early stopping, patience 20) | budget (fixed
                           # epochs); sets trainer.max_epochs and callbacks.early_stopping, so it comes after them
  - logger: tensorboard
  - paths: default
  - hydra: default
  - _self_
  - experiment: null       # conf/experiment/*: the paper's sweeps (applied last: they override)

experiment_name: adhoc   # set by conf/experiment/*; names the sweep directory
lambda_imp: 50.0         # the λ a schedule settles at (constant value, cold target, warm floor); paper: 50
seed: 0                  # training seed (init, shuffling); 0 is a real seed. null: unseeded
workers: 1               # processes generating a missing dataset (the data does not depend on it)
torch_threads: 1         # CPU threads for torch (null: torch's default); 1 is fastest for this small MLP
resume: null             # checkpoint to continue from, e.g. <run dir>/checkpoints/last.ckpt;
                         # checkpoints then keep going to that dir, logs and results to the new run dir
output_dir: ${hydra:runtime.output_dir}   # this run's directory (set by hydra.run/sweep below)
