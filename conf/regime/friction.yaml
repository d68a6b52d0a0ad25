# friction: MuJoCo's default contact, untuned: what a MuJoCo user gets without setting
# anything (condim 3, mu = 1 sliding, 0.005 torsional, 0.0001 rolling; default solref, solimp
# and pyramidal cone), chatter included: a sliding point contact with this model bounces on
# the surface (docs/data.md "Contact model"). impratio stays Menagerie's 10 (sim.impratio).
# Other settings as in smooth. See smooth.yaml for how a regime is applied.
regime: friction
plane:
  condim: 3
  friction: [1.0, 0.005, 0.0001]
  solref: [0.02, 1.0]
  solimp: [0.9, 0.95, 0.001, 0.5, 2.0]
sim:
  friction_cone: pyramidal
# phi with a 1 mm tolerance (docs/data.md "Contact regimes"): the chatter's gaps are all under 1 mm (at most
# 10 um, median 1.6 um), so geometric contact (tolerance 0) would label sliding contact as free 335
# times per circle on the flat plane; with 1 mm, phi = 1 while the tip slides and the contact fraction
# is the frictionless one. Geometric contact: env.phi.tolerance=0 (pgnn.train: scenario.envs.<env>.phi.tolerance=0).
phi:
  tolerance: 0.001
