# @package _global_
# Models a controller can use (issue 24, docs/models.md): the FFNN against the models on the
# rigid-body prior in the regimes and planes where every FFNN rollout left the path, 10 seeds,
# the paper's protocol; the prior exact or wrong, and the data excited or not, by slice:
#   python -m pgnn.train -m experiment=controllable hydra/launcher=ensemble                    # 120 runs
#   python -m pgnn.train -m experiment=controllable model=residual,contact_force ++model.prior.error=0.1 \
#       hydra/launcher=ensemble                                                                # 80 runs
#   python -m pgnn.train -m experiment=controllable model=ffnn excitation=dither hydra/launcher=ensemble  # 40 runs
#   python -m pgnn.train -m experiment=controllable model=rigid_body seed=0 model.prior.error=0,0.1   # 8 runs
# Each run's directory names its prior error (none: a model without a prior) and excitation.
# ++ in ++model.prior.error=0.1: a multirun first composes the primary config (model=pgnn, which has no
# prior) with every single-valued override; a swept one (model.prior.error=0,0.1) needs no ++.
defaults:
  - override /hydra: experiment

experiment_name: controllable_${protocol.name}

hydra:
  sweep:
    dir: ${paths.output_dir}/study/${experiment_name}   # fixed: re-running a command resumes it
    subdir: regime=${regime.regime},excitation=${excitation.name},scenario=${scenario.name},model=${model.name},prior_error=${oc.select:model.prior.error,none},seed=${seed}
  sweeper:
    params:
      regime: smooth,friction
      scenario: flat,incline
      model: ffnn,residual,contact_force
      seed: 0,1,2,3,4,5,6,7,8,9
