"""Many trained models as one ``pgnn.sim.lockstep.RowsPredict``: networks of one architecture stacked.

Plain networks (``model=ffnn``, ``pgnn``, ``projected``: an ``MLP`` behind the normaliser, projected
or not) of equal layer widths and precision become the members of one ``StackedMLP``; a simulation
step evaluates every row of all of them in one call (``row_exact_forward``) (each row by its own
model's member, with its model's normaliser), then projects the projected models' rows as
``DynamicsModule.predict`` does. Every other model (a structured one, whose rigid-body prior is
MuJoCo work per state anyway, or a baseline) is called on its own rows, as alone.

A row's q̈ must not depend on which other rows share the call: otherwise a run's rollouts would
depend on the sweep it was rolled out with (a diverging rollout amplifies any rounding difference,
and 40 one-epoch runs rolled out with a batched product differed from each alone by a relative
3,551.6 on some score). torch's matrix products do not promise that (``baddbmm`` of 40 members and of one
round differently at a few rows per member, and both differ from ``nn.Linear``), so the stack
evaluates each layer as a product and a sum over the input dimension (``row_exact_forward``), which
adds every row's terms in one fixed order whatever the number of members and rows. A lone run
(``pgnn.training.rollouts.evaluate_run``) is the same stack with one member, so rolling out in
lockstep and alone give bitwise the same rollouts.json (tests/test_lockstep_rollouts.py); both
equal ``DynamicsModule.predict`` to float32 rounding.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from pgnn.modules import losses
from pgnn.modules.dynamics_module import DynamicsModule
from pgnn.modules.networks import MLP
from pgnn.modules.predictors import network_predictor
from pgnn.modules.stacked import StackedMLP
from pgnn.sim import Scene
from pgnn.sim.harness import Predict
from pgnn.sim.lockstep import RowsPredict

_LAYOUTS_KEPT = 64  # member patterns a stack remembers (a rollout has a few: rows stop rarely)


class _Stack:
    """Networks of one architecture, precision and projection: weights and normalisers stacked (K, ...)."""

    def __init__(self, networks: Sequence[DynamicsModule]) -> None:
        self.params = [p.detach() for p in StackedMLP([n.net for n in networks]).parameters()]
        norms = [n.normaliser for n in networks]
        self.stats = {k: torch.stack([getattr(m, k) for m in norms]).unsqueeze(1) for k in ("x_mean", "x_std")}
        self.stats |= {k: torch.stack([getattr(m, k) for m in norms]).unsqueeze(1) for k in ("y_mean", "y_std")}
        self.dtype = norms[0].x_mean.dtype
        self.projection = networks[0].projection
        self.second_order = bool(networks[0].hparams.get("second_order", False))
        self.k = len(networks)
        self._layouts: dict[bytes, tuple[np.ndarray, int]] = {}

    @torch.no_grad()
    def __call__(self, member: np.ndarray, q, qd, tau, u, phi, *, jc, minv_a, jdot_qd) -> np.ndarray:
        """q̈ (B, 7) of rows whose member is ``member`` (B,), physical units in and out (float64 numpy)."""
        place, width = self._layout(member)
        x = np.concatenate([q, qd, tau, u, phi[:, None]], axis=1, dtype=np.float32)  # as _tensor: float32 first
        padded = np.zeros((self.k * width, x.shape[1]), dtype=np.float32)
        padded[place] = x
        padded = torch.from_numpy(padded).view(self.k, width, -1).to(self.dtype)
        h = (padded - self.stats["x_mean"]) / self.stats["x_std"]  # Normaliser.normalise_x, per member
        y = row_exact_forward(self.params, h) * self.stats["y_std"] + self.stats["y_mean"]  # denormalise_y
        qdd = y.reshape(self.k * width, -1)[torch.from_numpy(place)]
        if self.projection is not None:
            qdd = self._project(qdd, *(_tensor(a, self.dtype) for a in (u, phi, jc, minv_a, jdot_qd)))
        return qdd.double().numpy()

    def _layout(self, member: np.ndarray) -> tuple[np.ndarray, int]:
        """Each row's place in the (K, width) padded stack (member-major, rows in order) and the width: the
        most rows any member has. Kept per ``member`` pattern, which changes only when rows stop."""
        key = member.tobytes()
        if key not in self._layouts:
            counts = np.bincount(member, minlength=self.k)
            order = np.argsort(member, kind="stable")
            slot = np.empty_like(member)
            slot[order] = np.arange(len(member)) - np.repeat(np.cumsum(counts) - counts, counts)
            width = int(counts.max())
            if len(self._layouts) >= _LAYOUTS_KEPT:
                self._layouts.clear()
            self._layouts[key] = (member * width + slot, width)
        return self._layouts[key]

    def _project(self, qdd: Tensor, u: Tensor, phi: Tensor, jc: Tensor, minv_a: Tensor, jdot_qd: Tensor) -> Tensor:
        """``DynamicsModule.predict``'s projection of the rows' q̈."""
        direction = (
            torch.matmul(jc.transpose(-1, -2), u.unsqueeze(-1)).squeeze(-1)
            if self.projection == "euclidean"
            else minv_a
        )
        return losses.project_onto_contact(
            qdd=qdd, u=u, jc=jc, phi=phi, direction=direction, jdot_qd=jdot_qd if self.second_order else None
        )


def row_exact_forward(params: Sequence[Tensor], x: Tensor) -> Tensor:
    """``stacked_forward`` with each output a fixed-order sum: a row's result is independent of the others.

    ``params``: ``[weight0 (K, in, out), bias0 (K, 1, out), ...]``; ``x``: (K, B, in). Each layer is
    ``(x[..., None] * W[:, None]).sum(-2) + b`` (ReLU between layers), the same function as the
    batched product but added up in the same order for any K and B.
    """
    h = x
    n_layers = len(params) // 2
    for i in range(n_layers):
        h = (h.unsqueeze(-1) * params[2 * i].unsqueeze(1)).sum(-2) + params[2 * i + 1]
        if i < n_layers - 1:
            h = torch.relu(h)
    return h


def _tensor(a: np.ndarray, dtype: torch.dtype) -> Tensor:
    """As ``predictors``: float64 numpy -> float32 tensor, then the network's precision."""
    return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32)).to(dtype)


def stack_key(network: DynamicsModule) -> tuple | None:
    """What networks must share to be stacked (layer shapes, precision, projection), or None: not stackable."""
    if network.structure is not None or not isinstance(network.net, MLP):
        return None
    shapes = tuple(tuple(p.shape) for p in network.net.parameters())
    second = bool(network.hparams.get("second_order", False))
    return shapes, network.normaliser.x_mean.dtype, network.projection, second


def lockstep_predictor(models: Sequence[DynamicsModule | Predict], scene: Scene) -> RowsPredict:
    """The models (a trained network, or any ``Predict``: a baseline) as one ``RowsPredict`` in ``scene``.

    Networks with the same ``stack_key`` form one stack (one call per step for all their rows); every
    other model is called on each group of its rows (``pgnn.sim.lockstep.per_model``).
    """
    keys = [stack_key(m) if isinstance(m, DynamicsModule) else None for m in models]
    stacks: dict[tuple, list[int]] = {}
    for i, key in enumerate(keys):
        if key is not None:
            stacks.setdefault(key, []).append(i)
    built = {key: _Stack([models[i] for i in members]) for key, members in stacks.items()}
    member_of = np.full(len(models), -1)
    for members in stacks.values():
        member_of[members] = np.arange(len(members))
    alone = {
        i: network_predictor(m, scene) if isinstance(m, DynamicsModule) else m
        for i, (m, key) in enumerate(zip(models, keys, strict=True))
        if key is None
    }
    stack_of = np.array([-1 if key is None else list(stacks).index(key) for key in keys])

    def predict(q, qd, tau, u, phi, *, jc, minv_a, jdot_qd, models, groups) -> np.ndarray:
        out = np.empty_like(q)
        contact = {"jc": jc, "minv_a": minv_a, "jdot_qd": jdot_qd}
        for s, key in enumerate(built):
            rows = np.flatnonzero(stack_of[models] == s)
            if len(rows):
                member = member_of[models[rows]]
                out[rows] = built[key](member, q[rows], qd[rows], tau[rows], u[rows], phi[rows], **_at(contact, rows))
        for group in np.unique(groups[stack_of[models] < 0]):
            rows = np.flatnonzero(groups == group)
            out[rows] = alone[int(models[rows[0]])](
                q[rows], qd[rows], tau[rows], u[rows], phi[rows], **_at(contact, rows)
            )
        return out

    return predict


def _at(arrays: dict[str, np.ndarray], rows: np.ndarray) -> dict[str, np.ndarray]:
    return {k: v[rows] for k, v in arrays.items()}
