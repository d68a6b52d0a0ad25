# python -m pgnn.generate env=<flat_horizontal|incline_horizontal|flat_vertical> [workers=N]
defaults:
  - env: flat_horizontal
  - paths: default
  - override hydra/job_logging: stdout
  - _self_

workers: 1          # processes simulating trajectories in parallel (the data does not depend on it)

hydra:
  run:
    dir: .          # generation writes only into paths.data_dir
  output_subdir: null
