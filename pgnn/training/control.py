"""The test metrics that need MuJoCo at the test states: the tip's Jacobian where a sample is free, and the
control metrics (``tau_jacobian_error``, ``off_path_nmse``; ``pgnn.sim.authority``), for networks and baselines alike.

MuJoCo's side is computed once per group (``ControlTruth``) and every member is scored against it
through its ``Predict`` (``pgnn.modules.predictors``): nothing here knows what kind of model it scores.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch
from torch import Tensor

from pgnn.data.datamodule import ContactDataModule
from pgnn.modules.baselines import physical_inputs
from pgnn.modules.scoring import pooled_nmse, score_test_outputs
from pgnn.sim import Predict, Scene
from pgnn.sim.authority import CONTACT_KEYS, STATES_PER_ENV, Authority

PredictIn = Callable[[str, Scene], Predict]  # (env name, its scene) -> the model in that env


class ControlTruth:
    """MuJoCo's side of a data module's test metrics: one ``Authority`` per env (the tip Jacobian of every test row
    is the data module's, ``parts["test"]["j_tip"]``, which the members' own test metrics read too).

    Args:
        datamodule: A set-up ``ContactDataModule``.
        count: States per test environment for the control metrics (``pgnn.sim.authority.STATES_PER_ENV``).
    """

    def __init__(self, datamodule: ContactDataModule, *, count: int = STATES_PER_ENV) -> None:
        rows = datamodule.parts["test"]
        inputs = physical_inputs(datamodule, part="test")
        env = rows["env"].cpu().numpy()
        self.env_names = datamodule.env_names
        self.authorities: dict[int, Authority] = {}
        for e in np.unique(env).tolist():
            name = self.env_names[e]
            at = env == e
            scene = datamodule.scene(name)
            contact = {k: rows[k][at].cpu().double().numpy() for k in CONTACT_KEYS}
            state = {f: inputs[f][at] for f in ("q", "qd", "tau")}
            self.authorities[e] = Authority(scene, datamodule.envs[name], name, **state, contact=contact, count=count)

    def score(self, out: dict[str, Tensor], predict_in: PredictIn, *, second_order: bool) -> dict:
        """The test metrics of one model: ``score_test_outputs`` with the tip Jacobian, plus the control metrics.

        Args:
            out: The model's test outputs (``MemberGroup.test_outputs[k]``, ``baseline_test_outputs``).
            predict_in: The model as a ``Predict`` in a test environment.
            second_order: As ``score_test_outputs``.

        Returns:
            ``score_test_outputs``'s metrics (``per_env`` keyed by env index) with ``control_scores``'s:
            ``tau_jacobian_error`` (median over the subsampled states; ``..._contact`` over those in contact) and
            ``off_path_nmse`` (pooled nMSE over the moved
            states) of the whole test set and of each environment.
        """
        test = score_test_outputs(out, second_order=second_order)
        errors, phis, preds, labels = [], [], [], []
        for e, authority in self.authorities.items():
            predict = predict_in(self.env_names[e], authority.scene)
            errors.append(authority.jacobian_errors(predict))
            phis.append(authority.contact["phi"])
            preds.append(authority.off_path_prediction(predict))
            labels.append(authority.moved_qacc)
            test["per_env"][e].update(control_scores(errors[-1], phis[-1], preds[-1], labels[-1]))
        test.update(control_scores(*(np.concatenate(a) for a in (errors, phis, preds, labels))))
        return test


def control_scores(errors: np.ndarray, phi: np.ndarray, pred: np.ndarray, label: np.ndarray) -> dict[str, float]:
    """The control metrics from the per-state ∂q̈/∂τ errors, the states' φ and the off-path predictions and labels.

    ``tau_jacobian_error`` is the median over every state; ``tau_jacobian_error_contact`` over the in-contact
    states alone (NaN without any): where most states are free, a model with an exact prior scores ~0 on the
    first whatever its contact part does, and the second says how it does in contact.
    """
    with np.errstate(invalid="ignore", over="ignore"):
        off_path = pooled_nmse(torch.from_numpy(pred), torch.from_numpy(label))
    contact = errors[phi > 0.5]
    return {
        "tau_jacobian_error": float(np.median(errors)),
        "tau_jacobian_error_contact": float(np.median(contact)) if contact.size else math.nan,
        "off_path_nmse": off_path,
    }
