"""Validation and test of a member group: every member's predictions on shared batches, and their scores.

A mixin of ``pgnn.modules.member_group.MemberGroup`` (the Lightning hooks ``validation_step``,
``test_step`` and their epoch ends), kept apart from training. Predictions are standardised q̈ as
each member was trained: through its structure (``pgnn.modules.structure``) and, where it
projects, its projection, and its wall where it has one (``pgnn.modules.wall``). ``val/mse`` is
the MSE of standardised q̈ for every model (a residual model's included, though it trains on its
scaled residual), so early stopping and the validation curves of all models are in one unit.
"""

from __future__ import annotations

import torch
from torch import Tensor

from pgnn.modules import losses
from pgnn.modules.member_step import predictions, project
from pgnn.modules.scoring import score_test_outputs, validation_metrics
from pgnn.modules.structure import residual_weights
from pgnn.modules.wall import wall_qdd

WALL_INPUTS = ("tip_dist", "tip_vn", "u", "jc", "phi", "jdot_qd", "minv_jct")  # what the wall reads of a batch


class MemberEvaluation:
    """Validation and test hooks of ``MemberGroup`` (which provides the state they read)."""

    def _predict(self, batch: dict[str, Tensor], projected: Tensor) -> Tensor:
        """(K, B, n) standardised predictions of every member on a shared batch, projected where ``projected``."""
        if self.structure is None:
            pred = self(batch["x"])
        else:
            params = list(self.net.parameters())
            stacked = {**batch, "x": batch["x"].expand(self.k, *batch["x"].shape)}
            pred = predictions(params, stacked, self.settings.variants, self.normaliser.structure_stats())
        if bool(projected.any()):
            keys = ("u", "jc", "phi", "jdot_qd", "minv_a", "minv_jct")  # minv_jct: a structured model's own M
            shared = {key: batch[key].expand(self.k, *batch[key].shape) for key in keys if key in batch}
            settings = {**self.member_settings(), "projected": projected}
            pred = project(pred, shared, settings, self.normaliser.y_mean, self.normaliser.y_std)
        return self._walled(pred, batch)

    def member_walls(self) -> list[float | None]:
        """Each member's wall frequency (``MemberSpec.wall_hz``; a checkpoint from before it: the prior's), or None."""
        shared = (self.hparams.get("prior") or {}).get("wall_hz")
        return [spec.wall_hz if spec.wall_hz is not None else shared for spec in self.specs]

    def _walled(self, pred: Tensor, batch: dict[str, Tensor]) -> Tensor:
        """``pred`` (K, B, n) with each walled member's rows below the floor lifted (``pgnn.modules.wall``)."""
        walls = self.member_walls()
        if all(wall_hz is None for wall_hz in walls):
            return pred
        norm = self.normaliser
        rows = {key: batch[key].double().expand(self.k, *batch[key].shape) for key in WALL_INPUTS}
        predicted = norm.denormalise_y(pred).double()
        direction = losses.mass_direction(rows)
        for wall_hz in sorted({w for w in walls if w is not None}):
            qdd = wall_qdd(
                predicted,
                **{key: rows[key] for key in WALL_INPUTS if key != "minv_jct"},
                direction=direction,
                floor=norm.dist_floor,
                wall_hz=wall_hz,
            )
            members = torch.tensor([w == wall_hz for w in walls], device=pred.device).view(-1, 1, 1)
            lifted = members & (qdd != predicted).any(-1, keepdim=True)  # this wall's members' rows it moved
            pred = torch.where(lifted, norm.normalise_y(qdd).to(pred.dtype), pred)  # the others exactly as they were
        return pred

    def validation_step(self, batch: dict[str, Tensor], batch_idx: int) -> None:
        pred = self._predict(batch, self.projected)  # (K, B, n), as trained this epoch
        err = (pred - batch["y"]) ** 2
        if self.structure is not None:  # what it trains on: the residual it leaves, scaled per joint
            err = err * residual_weights(self.normaliser.structure_stats()) ** 2
        self._sums.add("val/sq", err.sum(dim=(1, 2)))
        self._sums.add("val/count", torch.full((), float(err[0].numel()), device=err.device))
        phi = batch["phi"].expand(pred.shape[0], -1)
        s = losses.members_contact_acceleration(self.normaliser.denormalise_y(pred), batch, self.settings.second_order)
        self._sums.add("val/viol", losses.violation_sums(s, phi=phi))

    def on_validation_epoch_end(self) -> None:
        sums = self._sums.take("val/")
        if sums:
            self.val_metrics = validation_metrics(sums)
            self._log_members(self.val_metrics)

    def on_test_epoch_start(self) -> None:
        self._test_batches = []

    def test_step(self, batch: dict[str, Tensor], batch_idx: int) -> None:
        self._test_batches.append({**batch, "pred": self._predict(batch, self.settings.projects).detach()})

    def on_test_epoch_end(self) -> None:
        keys = [k for k in self._test_batches[0] if k != "pred"]
        shared = {k: torch.cat([b[k] for b in self._test_batches]) for k in keys}
        preds = torch.cat([b["pred"] for b in self._test_batches], dim=1)  # (K, N, n)
        self._test_batches = []
        qdd_true = self.normaliser.denormalise_y(shared["y"])
        self.test_outputs, self.test_metrics = [], []
        for k, spec in enumerate(self.specs):
            qdd_pred = self.normaliser.denormalise_y(preds[k])
            out = {**shared, "pred": preds[k], "qdd_pred": qdd_pred, "qdd_true": qdd_true}
            self.test_outputs.append(out)
            self.test_metrics.append(score_test_outputs(out, second_order=spec.second_order))
        self._log_members([{f"test/{key}": value for key, value in m.items()} for m in self.test_metrics])
