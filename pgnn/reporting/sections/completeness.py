"""The "Completeness" section: jobs finished against those expected, and every job or file left out."""

from __future__ import annotations

from pgnn.reporting.sections.base import Section


class Completeness(Section):
    """How many jobs finished; the jobs without a result, the unusable results and the repeats, by path."""

    def markdown(self) -> list[str]:
        sweep, label = self.scope.sweep, self.scope.label
        found = sweep.finished_jobs
        lines = ["## Completeness", ""]
        if sweep.expected_jobs is not None:
            status = "complete" if found >= sweep.expected_jobs and not sweep.unfinished else "**INCOMPLETE**"
            lines.append(f"{found} of {sweep.expected_jobs} expected jobs finished: {status}.")
        else:
            lines.append(f"{found} finished runs (no multirun.yaml to say how many were expected).")
        if sweep.unfinished:
            lines += ["", f"{len(sweep.unfinished)} jobs started but left no results.json (failed, killed or running):"]
            lines += [f"- `{label(u.path)}` ({u.scenario}, {u.model}, seed {u.seed})" for u in sweep.unfinished]
        if sweep.skipped:
            lines += ["", "Unusable results files:", *[f"- `{label(s.path)}`: {s.reason}" for s in sweep.skipped]]
        if sweep.repeats:
            lines += ["", f"{len(sweep.repeats)} runs repeat a setting and seed already found; each is counted once:"]
            lines += [f"- `{label(r.path)}` repeats `{label(r.kept)}` ({r.agreement})" for r in sweep.repeats]
        return [*lines, ""]
