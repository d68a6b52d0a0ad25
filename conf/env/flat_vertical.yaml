# Flat plane, vertical circles (y-z plane) centred at the surface: the lower half
# slides along the plane, the upper half is free motion.
defaults:
  - scene@_here_: panda_cone
  - _self_
  - /regime@_here_: ${regime}   # last: the regime overrides this file (conf/regime/)
  - /excitation@excitation: ${excitation}   # the excitation node (conf/excitation/)

name: flat_vertical
n_trajectories: 60
period_s: 10.0
seed: 0

circle:
  orientation: vertical        # [a, y0 + r cos t, z0 + r sin t]
  radii: [0.06, 0.075]         # paper, scenario (3)
  centre: [-0.05, 0.0, 0.0]
  start_deg: 90.0              # starts at the top, in free motion, not at a contact switch (0, 180 deg)
  offset_range: [0.02, 0.02, 0.005]
  press_depth: 0.005
  waypoints: 100

plane:
  incline_deg: 0.0
