# Baseline FFNN (paper 5.1): MSE only, the penalty is never evaluated.
name: ffnn
use_penalty: false
baseline: null           # a trained network; constant | linear | rigid_body: conf/model/<that>.yaml
projection: null         # no projection onto the constraint (conf/model/projected.yaml sets one)

net:
  _target_: pgnn.modules.networks.MLP
  in_dim: 25               # 3n + 4: q, qd, tau (7 each), u (3), phi
  hidden: [21, 21, 21]     # paper
  out_dim: 7

optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-3               # paper

loss:                      # used when use_penalty is true
  penalty: hinge           # hinge (paper) | squared_hinge
  second_order: false      # true: constraint u^T (J_c qdd + Jdot_c qd) (paper Eq. 7); paper drops Jdot term
