"""Every model as a ``pgnn.sim.harness.Predict``: what the closed loop and the control metrics call.

A ``Predict`` takes numpy float64 states, torques and the contact geometry at those states and
returns q̈ in rad/s². A network computes in its own precision (float32 by default); a model with
the rigid-body prior in it (``model=residual``, ``model=contact_force``) evaluates its prior at
the given states in the run's scene (``pgnn.sim.prior``), so the caller only passes the scene.
"""

from __future__ import annotations

import numpy as np
import torch

from pgnn.modules.baselines import baseline_predictor
from pgnn.modules.dynamics_module import DynamicsModule
from pgnn.sim import Scene
from pgnn.sim.harness import Predict


def network_predictor(network: DynamicsModule, scene: Scene) -> Predict:
    """``DynamicsModule.predict`` on numpy float64 arrays, in ``scene`` (the env the model is used in).

    The contact geometry goes to the models that read it (projected and structured ones).
    """
    projected = network.projection is not None

    def predict(
        q: np.ndarray,
        qd: np.ndarray,
        tau: np.ndarray,
        u: np.ndarray,
        phi: np.ndarray,
        *,
        jc: np.ndarray,
        minv_a: np.ndarray,
        jdot_qd: np.ndarray,
    ) -> np.ndarray:
        inputs = [_tensor(a) for a in (q, qd, tau, u, phi)]
        contact = {"jc": _tensor(jc), "minv_a": _tensor(minv_a), "jdot_qd": _tensor(jdot_qd)} if projected else {}
        return network.predict(*inputs, **contact).double().numpy()

    return predict


def _tensor(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))


def baseline_predict(name: str, datamodule, *, env: str) -> Predict:
    """``baseline_predictor`` as a ``Predict``: a baseline reads none of the contact geometry."""
    baseline = baseline_predictor(name, datamodule, env=env)

    def predict(
        q: np.ndarray, qd: np.ndarray, tau: np.ndarray, u: np.ndarray, phi: np.ndarray, **contact: np.ndarray
    ) -> np.ndarray:
        return baseline(q, qd, tau, u, phi)

    return predict
