# Flat plane, horizontal circles pressed onto it: contact for (nearly) the whole circle.
defaults:
  - scene@_here_: panda_cone
  - _self_
  - /regime@_here_: ${regime}   # last: the regime overrides this file (conf/regime/)
  - /excitation@excitation: ${excitation}   # the excitation node (conf/excitation/)

name: flat_horizontal
n_trajectories: 60
period_s: 10.0                 # seconds per circle; 1 or 100 also match the paper's wording
seed: 0                        # seeds the radii/centre offsets of the circles

circle:
  orientation: horizontal      # [x0 + r cos t, y0 + r sin t, z0]
  radii: [0.05, 0.06, 0.065]   # paper, scenario (1)
  centre: [-0.05, 0.0, -0.003] # relative to the plane's surface centre (world axes), m
  start_deg: 0.0               # angle of the starting point (t = 0), deg
  offset_range: [0.02, 0.02, 0.002]  # uniform +- offsets of the centre per trajectory, m
  press_depth: 0.005           # the desired path never goes deeper than this under the surface, m
  waypoints: 100               # IK waypoints per circle (paper)

plane:
  incline_deg: 0.0
