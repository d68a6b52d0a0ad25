# Physical constants shared by every environment: robot, cone end effector, contact
# plane, simulation and controller. An environment file includes this and overrides only
# what it changes (e.g. plane.incline_deg). Units: metres, kilograms, seconds, radians.
robot:
  menagerie_name: franka_emika_panda
  entry: panda_nohand
  home_key: home                        # Menagerie keyframe used as the IK rest posture
  torque_limits: [87, 87, 87, 87, 12, 12, 12]   # N m, Franka Emika Panda datasheet

cone:
  attach_site: attachment_site
  height: 0.056                         # 40 mm scaled by 1.4 (paper: mm mesh x 0.0014)
  base_radius: 0.042                    # 30 mm scaled by 1.4
  segments: 48                          # vertices on the base circle of the visual mesh
  mass: 0.1                             # kg; a plastic cone of this size (not given in the paper)
  tip_radius: 0.002                     # collision sphere at the apex (see pgnn/sim/scene.py)
  rgba: [0.9, 0.45, 0.1, 1]

plane:
  size: [0.6, 0.475, 0.1]               # full extents (paper)
  pos: [0.55, 0.115, 0.28]              # box centre; paper: (0.8, 0.115, 0.28); x moved into reach
  incline_deg: 0.0
  condim: 1                             # frictionless normal contact; see docs/data.md "Contact model"
  friction: [0.3, 0.005, 0.0001]        # sliding, torsional, rolling
  solref: [0.02, 1.0]                   # MuJoCo defaults: time constant, damping ratio
  solimp: [0.9, 0.95, 0.001, 0.5, 2.0]
  rgba: [0.55, 0.6, 0.7, 1]

sim:
  timestep: 0.001                       # s; the controller runs every step
  record_hz: 100                        # samples per second written to the dataset
  settle_s: 3.0                         # s simulated before each circle, not recorded (clean starts, rollout.py):
                                        # the closed loop's slowest mode (Kp 180, Kd 120: -1.5/s) decays to 1 %
  integrator: implicitfast
  friction_cone: pyramidal
  impratio: 10                          # as in Menagerie's Panda
  solver_iterations: 100
  solver_tolerance: 1.0e-10
  warmstart: false                      # qacc depends on (q, qd, tau) only; see scene.py

phi:
  tolerance: 0.0                        # m; phi = 1 within this distance of the surface (0: geometric contact)

observation:                            # how q, qd, qdd, tau are recorded (pgnn/sim/observation.py)
  kind: exact                           # exact: MuJoCo's state and label; measured: see conf/regime/noisy.yaml
  q_noise_std: 0.0                      # rad, encoder noise (measured only)
  tau_noise_std: 0.0                    # N m, joint torque sensor noise (measured only)
  lowpass_hz: 20.0                      # zero-phase Butterworth cutoff for qd, qdd (measured only)

controller:                             # joint-space computed torque (paper: Kp 180, Kd 120)
  kp: 180.0
  kd: 120.0

ik:
  max_iterations: 500
  position_tolerance: 1.0e-5            # m
  axis_tolerance: 1.0e-4                # rad
  damping: 1.0e-3
  step_limit: 0.2                       # rad per iteration
  posture_gain: 0.05                    # null-space pull towards the rest posture, per iteration
  nullspace_tolerance: 1.0e-4           # rad; iterate until the posture has settled too

render:
  width: 640
  height: 480
  camera_offset: [-0.55, -1.1, 0.55]    # preview camera position relative to the plane's surface centre
