# python -m pgnn.generate env=<flat_horizontal|incline_horizontal|flat_vertical>
#                         [regime=smooth|friction|fast|noisy] [workers=N]
defaults:
  - env: flat_horizontal
  - regime: smooth   # merged onto env by conf/env/<env>.yaml; an explicit env.* override wins over it
  - excitation: none # none|dither: env.excitation (conf/excitation/); env.excitation.* overrides win
  - paths: default
  - override hydra/job_logging: stderr   # stdout holds only the dataset directory
  - _self_

workers: 1          # processes simulating trajectories in parallel (the data does not depend on it)

hydra:
  run:
    dir: .          # generation writes only into paths.data_dir
  output_subdir: null
