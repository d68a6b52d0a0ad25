"""Many trained models as one ``pgnn.sim.lockstep.RowsPredict``: networks of one architecture stacked.

Networks whose network is an ``MLP`` (``model=ffnn``, ``pgnn``, ``projected``, and the structured
models on the rigid-body prior: ``residual``, ``contact_force`` and their ``_pgnn`` and ``_wall``
variants) of equal ``stack_key`` become the members of one ``StackedMLP``; a simulation step evaluates
every row of all of them in one call (``row_exact_forward``) (each row by its own model's member, with
its model's normaliser), then does what ``DynamicsModule.predict`` does after the network: a
structured stack evaluates its prior (one ε and seed for all its members) at every row's state in
one call and builds each row's q̈ on it (``structured_qdd``, with the member's statistics and μ), a
projected stack projects, a stack with a wall holds each row above its member's floor. Every other
model (a baseline, or a structured model that is also projected) is called on its own rows, as alone.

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

import mujoco
import numpy as np
import torch
from torch import Tensor

from pgnn.modules import losses
from pgnn.modules.dynamics_module import DynamicsModule
from pgnn.modules.networks import MLP
from pgnn.modules.predictors import network_predictor, prior_inputs, tip_distances
from pgnn.modules.stacked import StackedMLP
from pgnn.modules.structure import EXTRA_PARAMETERS, structured_qdd
from pgnn.modules.wall import held_above_floor
from pgnn.sim import Scene
from pgnn.sim.harness import Predict
from pgnn.sim.lockstep import RowsPredict
from pgnn.sim.prior import rigid_body_prior

_LAYOUTS_KEPT = 64  # member patterns a stack remembers (a rollout has a few: rows stop rarely)


class _Stack:
    """Networks of one ``stack_key``: weights and normalisers stacked (K, ...), and a structured stack's
    prior (one for all its members: the same ε and seed), structure parameters and wall."""

    def __init__(self, networks: Sequence[DynamicsModule], scene: Scene) -> None:
        self.params = [p.detach() for p in StackedMLP([n.net for n in networks]).parameters()]
        norms = [n.normaliser for n in networks]
        self.stats = {k: _stacked(norms, k) for k in ("x_mean", "x_std", "y_mean", "y_std")}
        self.dtype = norms[0].x_mean.dtype
        first = networks[0]
        self.projection = first.projection
        self.second_order = bool(first.hparams.get("second_order", False))
        self.k = len(networks)
        self._layouts: dict[bytes, tuple[np.ndarray, int]] = {}
        self.structure = first.structure
        self.wall_hz = (first.prior or {}).get("wall_hz")
        if self.structure is not None:
            self.scene = scene
            self.prior = rigid_body_prior(scene, error=first.prior["error"], seed=first.prior["seed"])
            self.stats |= {k: _stacked(norms, k) for k in ("x_varied", "r_mean", "r_std")}
            self.stats["force_scale"] = _stacked(norms, "force_scale")  # (K, 1): per member, any of its rows
            self.floor = torch.stack([m.dist_floor for m in norms])  # (K,) float64
            extra = EXTRA_PARAMETERS[self.structure]  # (K, 1, 1) each, as a group's
            self.extra = [torch.stack([getattr(n, e).detach() for n in networks]) for e in extra]
            self.kinematics = mujoco.MjData(scene.model) if self.wall_hz is not None else None

    @torch.no_grad()
    def __call__(self, member: np.ndarray, q, qd, tau, u, phi, *, jc, minv_a, jdot_qd) -> np.ndarray:
        """q̈ (B, 7) of rows whose member is ``member`` (B,), physical units in and out (float64 numpy)."""
        place, width = self._layout(member)

        def padded(rows: np.ndarray) -> Tensor:  # (B, ...) -> (K, width, ...) in the network's precision
            out = np.zeros((self.k * width, *rows.shape[1:]), dtype=np.float32)
            out[place] = rows  # as _tensor: float32 first
            return torch.from_numpy(out).view(self.k, width, *rows.shape[1:]).to(self.dtype)

        x = padded(np.concatenate([q, qd, tau, u, phi[:, None]], axis=1))
        h = (x - self.stats["x_mean"]) / self.stats["x_std"]  # Normaliser.normalise_x, per member
        if self.structure is None:
            y = row_exact_forward(self.params, h) * self.stats["y_std"] + self.stats["y_mean"]  # denormalise_y
        else:
            h = torch.where(self.stats["x_varied"], h, torch.zeros_like(h))  # Normaliser.hold_unvaried
            prior_qdd, minv_jct = prior_inputs(self.prior, q, qd, tau, jc)
            batch = {"prior_qdd": padded(prior_qdd), "minv_jct": padded(minv_jct), "u": padded(u), "phi": padded(phi)}
            y = structured_qdd(self.structure, row_exact_forward(self.params, h), self.extra, batch, self.stats)
        qdd = y.reshape(self.k * width, -1)[torch.from_numpy(place)]
        if self.projection is not None:
            qdd = self._project(qdd, *(_tensor(a, self.dtype) for a in (u, phi, jc, minv_a, jdot_qd)))
        if self.wall_hz is not None:
            qdd = held_above_floor(
                qdd,
                *(_tensor(a, self.dtype) for a in (qd, u, phi)),
                **{k: _tensor(a, self.dtype) for k, a in (("jc", jc), ("jdot_qd", jdot_qd), ("minv_jct", minv_jct))},
                tip_dist=torch.from_numpy(tip_distances(self.scene, self.kinematics, q)),
                floor=self.floor[torch.from_numpy(member)],
                wall_hz=self.wall_hz,
            )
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
    """What networks must share to be stacked, or None: not stackable (a network that is not an ``MLP``,
    or a structured one that is also projected). Layer shapes, precision, projection; a structured
    model's structure and prior (ε, seed, wall), whose MuJoCo terms the stack evaluates once per row."""
    if not isinstance(network.net, MLP) or (network.structure is not None and network.projection is not None):
        return None
    shapes = tuple(tuple(p.shape) for p in network.net.parameters())
    second = bool(network.hparams.get("second_order", False))
    prior = network.prior or {}
    structured = (network.structure, *(prior.get(k) for k in ("error", "seed", "wall_hz")))
    return shapes, network.normaliser.x_mean.dtype, network.projection, second, structured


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
    built = {key: _Stack([models[i] for i in members], scene) for key, members in stacks.items()}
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


def _stacked(normalisers, name: str) -> Tensor:
    """(K, 1, ...) the normalisers' buffer ``name``, one per member."""
    return torch.stack([getattr(m, name) for m in normalisers]).unsqueeze(1)
