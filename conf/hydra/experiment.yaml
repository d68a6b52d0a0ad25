# Sweep layout of the experiments (conf/experiment/): outputs/multirun/<experiment>/<time_pid...>/,
# with one directory per job named by the overrides the experiment sweeps (each experiment
# sets hydra.sweep.subdir), e.g. scenario=flat,model=pgnn,seed=0.
defaults:
  - default
  - _self_

sweep:
  dir: ${paths.output_dir}/multirun/${experiment_name}/${pgnn_run_id:}
