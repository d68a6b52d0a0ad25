"""One trained forward-dynamics model: the network and its normaliser, as a checkpoint holds them.

Training happens in ``member_group.MemberGroup`` (K members at once, a single run being one);
every member's checkpoint is written in this module's format, so ``DynamicsModule.load`` reads the
checkpoint of any run, and ``predict`` (and ``pgnn.export``) take physical units.
"""

from __future__ import annotations

import hydra
import torch
from torch import Tensor, nn

from pgnn.modules import losses
from pgnn.modules.checkpoint import read_checkpoint
from pgnn.modules.normaliser import Normaliser
from pgnn.modules.physical import PhysicalDynamics


class DynamicsModule(nn.Module):
    """Forward dynamics ``(q, qd, tau, u, phi) -> qdd`` of one trained run.

    Args:
        net: Network on standardised inputs/outputs, ``(B, in_dim) -> (B, n)``.
        hparams: What the run was trained with (kept in its checkpoint as ``hyper_parameters``):
            use_penalty, lambda_imp, penalty, second_order, net_cfg, batch_size, dataset_hashes.
    """

    def __init__(self, *, net: nn.Module, hparams: dict | None = None) -> None:
        super().__init__()
        self.net = net
        self.normaliser = Normaliser(net.in_dim, net.out_dim)
        self.hparams = dict(hparams or {})

    @classmethod
    def load(cls, checkpoint_path: str, map_location: str | torch.device = "cpu") -> DynamicsModule:
        """Rebuild a trained model from a checkpoint alone (network from the stored ``net_cfg``)."""
        ckpt = read_checkpoint(checkpoint_path)
        hp = dict(ckpt["hyper_parameters"])
        model = cls(net=hydra.utils.instantiate(hp["net_cfg"]), hparams=hp)
        model.load_state_dict(ckpt["state_dict"])
        return model.to(map_location).eval()

    def forward(self, x: Tensor) -> Tensor:
        """Standardised ``x: (B, 25)`` -> standardised ``q̈: (B, 7)``."""
        return self.net(x)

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
    ) -> Tensor:
        """Joint accelerations in rad/s^2 from physical inputs.

        Args:
            q, qd, tau: (B, 7) joint positions (rad), velocities (rad/s), torques (N m).
            u: (B, 3) unit contact normal (zeros when free).
            phi: (B,) contact activation.
            jc, minv_a, jdot_qd: (B, 3, 7) contact Jacobian, (B, 7) M⁻¹J_cᵀu and (B, 3) J̇_c q̇ (the
                latter for a second-order model): needed by a projected model only, which projects
                its prediction onto the constraint with them.

        Returns:
            (B, 7) q̈ in rad/s^2.

        Raises:
            ValueError: a projected model without ``jc`` and ``minv_a``.
        """
        device = self.normaliser.x_mean.device
        qdd = PhysicalDynamics(self.net, self.normaliser)(*(t.to(device) for t in (q, qd, tau, u, phi)))
        if self.projection is None:
            return qdd
        if jc is None or minv_a is None:
            raise ValueError("a projected model's predict needs jc and minv_a (its projection's J_c and M⁻¹J_cᵀu)")
        jc, minv_a, u, phi = (t.to(device) for t in (jc, minv_a, u, phi))
        second = self.hparams.get("second_order", False)
        if second and jdot_qd is None:
            raise ValueError("a second-order projected model's predict needs jdot_qd")
        direction = (
            torch.matmul(jc.transpose(-1, -2), u.unsqueeze(-1)).squeeze(-1)
            if self.projection == "euclidean"
            else minv_a
        )
        return losses.project_onto_contact(
            qdd=qdd, u=u, jc=jc, phi=phi, direction=direction, jdot_qd=jdot_qd.to(device) if second else None
        )
