"""One trained forward-dynamics model: the network and its normaliser, for prediction and export.

Training happens in ``member_group.MemberGroup`` (K members at once, a single run being one); a
checkpoint is a ``MemberGroup``'s (``pgnn.modules.checkpoint``), so ``DynamicsModule.load`` reads the
checkpoint of any run, pgnn's or a plain ``lightning.Trainer``'s, and ``predict`` (and ``pgnn.export``)
take physical units.
"""

from __future__ import annotations

import dataclasses

import hydra
import torch
from torch import Tensor, nn

from pgnn.errors import CheckpointError
from pgnn.modules import losses
from pgnn.modules.checkpoint import read_checkpoint
from pgnn.modules.member_group import MemberGroup
from pgnn.modules.normaliser import Normaliser
from pgnn.modules.physical import PhysicalDynamics
from pgnn.modules.structure import EXTRA_PARAMETERS, structured_qdd
from pgnn.modules.wall import held_above_floor


class DynamicsModule(nn.Module):
    """Forward dynamics ``(q, qd, tau, u, phi) -> qdd`` of one trained run.

    Args:
        net: Network on standardised inputs/outputs, ``(B, in_dim) -> (B, n)``.
        hparams: What the run was trained with: its ``MemberSpec`` fields (use_penalty, penalty,
            second_order, projection, lambda_schedule, seed) and the group's net, optimizer,
            batch_size, dataset_hashes.
    """

    def __init__(self, *, net: nn.Module, hparams: dict | None = None) -> None:
        super().__init__()
        self.net = net
        self.hparams = dict(hparams or {})
        structure = self.structure
        n_joints = net.out_dim if structure is None else (net.in_dim - 4) // 3  # inputs: 3n + 4
        self.normaliser = Normaliser(net.in_dim, n_joints, prior=structure is not None)
        for name in EXTRA_PARAMETERS.get(structure, ()):  # a structure's own parameters (μ), one member's
            self.register_parameter(name, nn.Parameter(torch.zeros(1, 1)))

    @classmethod
    def load(
        cls, checkpoint_path: str, map_location: str | torch.device = "cpu", *, member: int | None = None
    ) -> DynamicsModule:
        """Rebuild a trained model from a checkpoint alone (a ``MemberGroup``'s, from its hyper-parameters).

        Args:
            member: Which member of a checkpoint of several (a plain Trainer's of a stacked group);
                None: the checkpoint's only one.

        Raises:
            CheckpointError: not a pgnn checkpoint (``read_checkpoint``), or ``member`` not in it.
        """
        ckpt = read_checkpoint(checkpoint_path)
        group = MemberGroup(**ckpt["hyper_parameters"])
        group.load_state_dict(ckpt["state_dict"])
        if member is None and group.k != 1:
            raise CheckpointError(
                f"{checkpoint_path!r} holds {group.k} members: say which one (member=0..{group.k - 1})"
            )
        return cls.from_group(group, member or 0).to(map_location).eval()

    @classmethod
    def from_group(cls, group: MemberGroup, k: int = 0) -> DynamicsModule:
        """Member ``k`` of ``group`` as one network (its weights copied)."""
        if not 0 <= k < group.k:
            raise CheckpointError(f"member {k} is not in a group of {group.k}")
        hp = group.hparams
        hparams = {**dataclasses.asdict(group.specs[k]), **{key: hp[key] for key in ("net", "optimizer", "batch_size")}}
        hparams.update({key: hp.get(key) for key in ("dataset_hashes", "structure", "prior")})
        model = cls(net=hydra.utils.instantiate(hp["net"]), hparams=hparams)
        model.net.load_state_dict(group.net.member_state_dict(k))
        model.normaliser.load_state_dict(group.normaliser.state_dict())
        with torch.no_grad():
            for name in EXTRA_PARAMETERS.get(model.structure, ()):
                getattr(model, name).copy_(getattr(group.net, name)[k])
        return model

    def forward(self, x: Tensor) -> Tensor:
        """Standardised ``x: (B, 25)`` -> standardised ``q̈: (B, 7)``."""
        return self.net(x)

    @property
    def structure(self) -> str | None:
        """``"residual"`` or ``"contact_force"`` for a model on the rigid-body prior, else None."""
        return self.hparams.get("structure")

    @property
    def prior(self) -> dict | None:
        """The prior's ``{"error": ε, "seed": s}`` of a structured model (``pgnn.sim.prior``), with its ``wall_hz``
        where the model has a wall (``MemberSpec.wall_hz``; a checkpoint from before kept it in the prior); else None.
        """
        prior, wall_hz = self.hparams.get("prior"), self.hparams.get("wall_hz")
        return prior if prior is None or wall_hz is None else {**prior, "wall_hz": wall_hz}

    @property
    def projection(self) -> str | None:
        """``"mass"`` or ``"euclidean"`` for a projected model (``model=projected``), else None."""
        return self.hparams.get("projection")

    @torch.no_grad()
    def predict(
        self,
        q: Tensor,
        qd: Tensor,
        tau: Tensor,
        u: Tensor,
        phi: Tensor,
        *,
        jc: Tensor | None = None,
        minv_a: Tensor | None = None,
        jdot_qd: Tensor | None = None,
        prior_qdd: Tensor | None = None,
        minv_jct: Tensor | None = None,
        tip_dist: Tensor | None = None,
    ) -> Tensor:
        """Joint accelerations in rad/s^2 from physical inputs.

        Args:
            q, qd, tau: (B, 7) joint positions (rad), velocities (rad/s), torques (N m).
            u: (B, 3) unit contact normal (zeros when free).
            phi: (B,) contact activation.
            jc, minv_a, jdot_qd: (B, 3, 7) contact Jacobian, (B, 7) M⁻¹J_cᵀu and (B, 3) J̇_c q̇ (the
                latter for a second-order model): needed by a projected model only, which projects
                its prediction onto the constraint with them.
            prior_qdd, minv_jct: (B, 7) the rigid-body prior's q̈ at (q, qd, tau) and (B, 7, 3) its
                M⁻¹J_cᵀ (``pgnn.sim.prior``, with ``self.prior``): needed by a structured model only.
            tip_dist: (B,) the tip's signed distance to the plane, m: needed (with ``jc`` and ``jdot_qd``)
                by a model with a wall only (``model.prior.wall_hz``, ``pgnn.modules.wall``).

        Returns:
            (B, 7) q̈ in rad/s^2.

        Raises:
            ValueError: a projected model without ``jc`` and ``minv_a``, or a structured one without
                the prior's terms.
        """
        device = self.normaliser.x_mean.device
        if self.structure is not None:
            qdd = self._structured(q, qd, tau, u, phi, prior_qdd=prior_qdd, minv_jct=minv_jct)
        else:
            qdd = PhysicalDynamics(self.net, self.normaliser)(*(t.to(device) for t in (q, qd, tau, u, phi)))
        if self.projection is not None:
            qdd = self._project(qdd, u, phi, jc=jc, minv_a=minv_a, jdot_qd=jdot_qd, minv_jct=minv_jct)
        if (self.prior or {}).get("wall_hz") is None:
            return qdd
        return self._wall(qdd, qd, u, phi, jc=jc, jdot_qd=jdot_qd, minv_jct=minv_jct, tip_dist=tip_dist)

    def _wall(self, qdd, qd, u, phi, *, jc, jdot_qd, minv_jct, tip_dist) -> Tensor:
        """``qdd`` held above the floor by the model's wall (``pgnn.modules.wall``), computed in float64."""
        if jc is None or jdot_qd is None or tip_dist is None:
            raise ValueError("a model with a wall needs jc, jdot_qd and tip_dist (pgnn.modules.wall)")
        return held_above_floor(
            qdd,
            qd,
            u,
            phi,
            jc=jc,
            jdot_qd=jdot_qd,
            minv_jct=minv_jct,
            tip_dist=tip_dist,
            floor=self.normaliser.dist_floor,
            wall_hz=self.prior["wall_hz"],
        )

    def _project(self, qdd, u, phi, *, jc, minv_a, jdot_qd, minv_jct) -> Tensor:
        """A projected model's q̈ moved onto the constraint (``losses.project_onto_contact``)."""
        device = qdd.device
        if jc is None or minv_a is None:
            raise ValueError("a projected model's predict needs jc and minv_a (its projection's J_c and M⁻¹J_cᵀu)")
        jc, minv_a, u, phi = (t.to(device) for t in (jc, minv_a, u, phi))
        second = self.hparams.get("second_order", False)
        if second and jdot_qd is None:
            raise ValueError("a second-order projected model's predict needs jdot_qd")
        if self.projection == "euclidean":
            direction = torch.matmul(jc.transpose(-1, -2), u.unsqueeze(-1)).squeeze(-1)
        elif self.structure is not None:  # the model's own mass matrix: its prior's (losses.mass_direction)
            prior_terms = {"minv_jct": minv_jct.to(device=device, dtype=qdd.dtype), "u": u.to(qdd.dtype)}
            direction = losses.mass_direction(prior_terms)
        else:
            direction = minv_a
        return losses.project_onto_contact(
            qdd=qdd, u=u, jc=jc, phi=phi, direction=direction, jdot_qd=jdot_qd.to(device) if second else None
        )

    def _structured(self, q, qd, tau, u, phi, *, prior_qdd: Tensor | None, minv_jct: Tensor | None) -> Tensor:
        """A structured model's physical q̈ (``pgnn.modules.structure.structured_qdd``) in its precision."""
        if prior_qdd is None or minv_jct is None:
            raise ValueError(f"a {self.structure} model's predict needs prior_qdd and minv_jct (its rigid-body prior)")
        norm = self.normaliser
        device, dtype = norm.x_mean.device, norm.x_mean.dtype
        q, qd, tau, u, phi, prior_qdd, minv_jct = (
            t.to(device=device, dtype=dtype) for t in (q, qd, tau, u, phi, prior_qdd, minv_jct)
        )
        x = norm.hold_unvaried(norm.normalise_x(torch.cat([q, qd, tau, u, phi.unsqueeze(1)], dim=1)))
        extra = [getattr(self, name) for name in EXTRA_PARAMETERS[self.structure]]
        batch = {"prior_qdd": prior_qdd, "minv_jct": minv_jct, "u": u, "phi": phi}
        return structured_qdd(self.structure, self.net(x), extra, batch, norm.structure_stats())
