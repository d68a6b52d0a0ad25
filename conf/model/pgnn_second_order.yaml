# PGNN with the paper's full constraint (Eq. 7): u^T (J_c qdd + Jdot_c qd) >= 0, where the paper's
# experiments drop the Jdot_c qd term (model=pgnn). Reported under its own name.
defaults:
  - pgnn
  - _self_

name: pgnn                 # the report names it "PGNN (second-order)" from loss.second_order
loss:
  second_order: true
