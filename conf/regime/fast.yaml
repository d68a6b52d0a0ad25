# fast: 1 s circles, i.e. 100 samples per circle at 100 Hz (the other reading of the
# paper's "100 points ... at 100 Hz"); frictionless as smooth. See smooth.yaml for how a
# regime is applied.
#
# On the 45 deg plane (incline_horizontal) this regime does not give what it is meant to:
# the tip is in contact for 11-12 % of the samples (smooth: 48.5 %) and joint 5 saturates
# in 12 % of them. No setting here fixes both (docs/data.md "Contact regimes"): the
# desired path has corners where the circle meets the surface (the press-depth clamp of
# pgnn.sim.circles.desired_tip_path) and the arm traces the circle at its wrist
# singularity (joints 5 and 7 within 8 deg of collinear, joint 5 swinging 1.3 rad per
# circle); at 1 s per circle both ask joint 5 for more than its 12 N m. Stiffer gains
# (controller.kp 2500, kd 100) keep the tip on the plane (contact 0.475) but saturate
# more (20 %), so the paper's gains stay.
regime: fast
period_s: 1.0
