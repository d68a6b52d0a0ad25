"""pgnn's ensemble launcher: ``python -m pgnn.train -m ... hydra/launcher=ensemble``.

Jobs of a sweep that may train together (equal ``pgnn.training.plan_job(cfg).group_key``) are trained
as the members of one group, each group in one process; jobs it cannot stack (another task function,
``hydra.job.chdir=true``, a config ``plan_job`` cannot read) run one at a time, as Hydra's basic launcher runs them.

- ``ensemble_launcher``: the Launcher plugin and its config (``hydra/launcher=ensemble``).
- ``_composing``: every job of a launch composed and planned, in several processes when there are many.
- ``_grouping``: which jobs train together; groups ordered heaviest first.
- ``_worker``: what one process does for a group (each job's bookkeeping as ``run_job`` does it).
- ``_manifest``: ``<sweep dir>/ensemble_groups.json``.
- ``_hydra_compat``: every use of Hydra's internals.

The modules behind the launcher start with ``_`` so that Hydra's plugin scan skips them: it runs every
other module of the package again, which would replace the classes the launcher already imported.
"""
