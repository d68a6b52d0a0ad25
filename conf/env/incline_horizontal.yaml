# 45 deg plane, horizontal circles crossing it: part of each circle slides on the
# surface (the part that would be under it), the rest is free motion.
defaults:
  - scene@_here_: panda_cone
  - _self_
  - /regime@_here_: ${regime}   # last: the regime overrides this file (conf/regime/)
  - /excitation@excitation: ${excitation}   # the excitation node (conf/excitation/)

name: incline_horizontal
n_trajectories: 60
period_s: 10.0
seed: 0

circle:
  orientation: horizontal
  radii: [0.065, 0.07, 0.075, 0.08]   # paper, scenario (2)
  centre: [0.0, 0.0, 0.0]      # at the inclined surface centre: half of each circle lies under it
  start_deg: 0.0               # starts at the deepest point, mid-contact
  offset_range: [0.01, 0.02, 0.01]
  press_depth: 0.005
  waypoints: 100

plane:
  incline_deg: 45.0
