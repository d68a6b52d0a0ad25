# The contact-force model with the paper's penalty: λ·L_IMP (Eq. 11) on its predictions, λ from
# lambda_schedule (docs/models.md). Its contact force can only push; the penalty also acts on what the
# network adds through the prior's error and the friction cone's tangential part.
defaults:
  - contact_force
  - _self_

name: contact_force_pgnn
use_penalty: true
