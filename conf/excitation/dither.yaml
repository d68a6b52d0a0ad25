# dither: seeded, band-limited torque noise added to the controller's torque during generation
# (pgnn/sim/excitation.py; docs/data.md "Excitation"), so the applied torque is no longer a
# function of the state and the reference: closed-loop data that identify how torque moves the
# arm. The applied (and recorded) torque is clip(controller + dither) to the motor limits; the
# labels are MuJoCo's q̈ for it. Seeded per trajectory from env.seed and the circle index.
# See none.yaml for how an excitation is applied.
#
# Level: 5 % of the controller's torque RMS per joint, the larger of the flat and the 45°
# plane's, measured without excitation (regime smooth, default 10 s circles, the first 8
# trajectories of each env; N m):
#   flat_horizontal     0.0452  22.7362  0.5187  17.6103  0.6016  1.533   0.0009
#   incline_horizontal  0.4085  19.7424  0.4754  15.7339  1.3381  1.0403  0.0313
#   5 % of the larger   0.0204   1.137   0.0259   0.8805  0.0669  0.0767  0.00157  (rounded below)
# Joints 2 and 4 carry the arm's weight, so their RMS (and dither) is mostly the static
# gravity torque's. On the flat plane joints 1, 5-7 move little and the dither is larger than
# their own torque's variation: it is what makes their accelerations vary at all.
# Bandwidth: 20 Hz, below the 50 Hz Nyquist frequency of the 100 Hz samples (the `noisy`
# regime's filter cutoff) and above the closed loop's ~19 Hz fast pole (Kp 180, Kd 120: poles
# at 1.5 and 118.5 1/s), so the controller cannot cancel most of it before it moves the arm.
name: dither
level: [0.02, 1.1, 0.026, 0.88, 0.067, 0.077, 0.0016]   # N m, RMS per joint over each trajectory's stream
bandwidth_hz: 20.0                                     # no power above it (ideal low-pass), none at 0 Hz
