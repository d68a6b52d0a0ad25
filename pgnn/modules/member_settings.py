"""What each member of a group trains with: its ``MemberSpec``, the group's ``AdamSettings``, and the
members' settings as tensors (``MemberSettings``), built once from the specs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import hydra
import torch
from torch import Tensor, nn

from pgnn.modules.gradient_probe import DIAGNOSTIC_EVERY
from pgnn.modules.member_step import Variants

PROJECTIONS = (None, "mass", "euclidean")
ADAPTIVE_KINDS = (None, "annealing", "relobralo")

# Adam's settings the member step implements; any other value is a different update rule.
ADAM_FIXED = {"weight_decay": 0, "amsgrad": False, "maximize": False, "differentiable": False}


@dataclass(frozen=True)
class MemberSpec:
    """What one member trains with beyond what the group shares.

    Attributes:
        use_penalty: PGNN (L_IMP in the loss) or FFNN (never computes it).
        penalty: ``"hinge"`` or ``"squared_hinge"``.
        second_order: Include ``uᵀ J̇_c q̇`` in the constraint.
        projection: Project the prediction onto the constraint in the forward pass: ``"mass"``
            (the mass-matrix metric, Gauss's principle), ``"euclidean"``, or None (no projection).
        projection_warm_start: Epochs trained without the projection first (HardNet's warm start).
        lambda_schedule: The λ schedule's config (``_target_`` a class of ``pgnn.modules.lambda_rules`` and
            its parameters, as ``conf/lambda_schedule/`` without ``name``); None, or no penalty: λ = 0.
        seed: The member's seed: its network's initial weights, minibatch order and ReLoBRaLo lookback
            draws (None: initial weights from the global RNG, order and draws of seed 0).
        wall_hz: The wall of a model on the prior (``model.prior.wall_hz``, ``pgnn.modules.wall``), or None.
            It never acts on training rows, so members with and without it train alike; it acts on the
            member's validation and test predictions.
    """

    use_penalty: bool
    penalty: str = "hinge"
    second_order: bool = False
    projection: str | None = None
    projection_warm_start: int = 0
    lambda_schedule: dict | None = None
    seed: int | None = 0
    wall_hz: float | None = None

    @property
    def draw_seed(self) -> int:
        """The seed of the member's minibatch order and lookback draws (0 for a member without a seed)."""
        return self.seed if self.seed is not None else 0

    def build_schedule(self) -> Callable[[int], float] | None:
        """The member's λ schedule, ``epoch -> λ`` (None: no penalty, or no schedule: λ = 0)."""
        if not self.use_penalty or self.lambda_schedule is None:
            return None
        return hydra.utils.instantiate(self.lambda_schedule)


@dataclass(frozen=True)
class AdamSettings:
    """``torch.optim.Adam``'s lr, betas and eps (the group's optimiser)."""

    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8

    def __post_init__(self) -> None:  # from a checkpoint's hyper-parameters the betas are a list
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))

    def as_dict(self) -> dict:
        """The settings as plain values (a group's ``optimizer`` hyper-parameter)."""
        return {"lr": self.lr, "betas": list(self.betas), "eps": self.eps}


def adaptive_settings(schedule: Any) -> dict:
    """An adaptive λ rule's settings for the member step (``{}`` for a schedule of the epoch alone, or None).

    ``{"kind": "annealing" | "relobralo", "start", "alpha", ...}``: ``pgnn.modules.lambda_rules.Annealing``
    or ``ReLoBRaLo``; ValueError naming a kind that is neither rule.
    """
    kind = getattr(schedule, "adaptive", None)
    if kind is None:
        return {}
    if kind not in ADAPTIVE_KINDS:
        raise ValueError(f"adaptive kind {kind!r} is not annealing or relobralo")
    names = ("update_every",) if kind == "annealing" else ("temperature", "expected_rho")
    names = ("start", "alpha", *names)
    return {"kind": kind, **{name: getattr(schedule, name) for name in names}}


class MemberSettings(nn.Module):
    """The members' settings, one entry per member, as the member step reads them; fixed for the group's life.

    The tensors are buffers, so they follow the group to its device, and not persistent: settings
    come from the configs, not from checkpoints (a checkpoint's ``state_dict`` does not hold them).

    Args:
        specs: Each member's spec.
        schedules: Each member's λ schedule (``MemberSpec.build_schedule``; None: λ = 0).

    Raises:
        ValueError: a schedule's adaptive kind is neither annealing nor relobralo.
    """

    use_penalty: Tensor  # (K,) bool: the member's loss has L_IMP
    squared_hinge: Tensor  # (K,) bool: its penalty is the squared hinge
    second_order: Tensor  # (K,) bool: its constraint includes uᵀ J̇_c q̇
    projects: Tensor  # (K,) bool: it projects its prediction (after its warm start)
    euclidean: Tensor  # (K,) bool: in the Euclidean metric (else the mass matrix's)
    annealing: Tensor  # (K,) bool: its λ is adaptive, by learning-rate annealing
    relobralo: Tensor  # (K,) bool: its λ is adaptive, by ReLoBRaLo
    adaptive_alpha: Tensor  # (K,) float: the adaptive rule's α (0 where none)
    relobralo_temperature: Tensor  # (K,) float: ReLoBRaLo's T (1 where none)
    lambda_start: Tensor  # (K,) float: the adaptive λ's start (0 where none)

    def __init__(self, specs: Sequence[MemberSpec], schedules: Sequence[Any]) -> None:
        super().__init__()
        adaptive = [adaptive_settings(schedule) for schedule in schedules]
        kinds = [a.get("kind") for a in adaptive]
        squared = [s.penalty == "squared_hinge" for s in specs]
        projects = [s.projection is not None for s in specs]
        flags = {
            "use_penalty": [s.use_penalty for s in specs],
            "squared_hinge": squared,
            "second_order": [s.second_order for s in specs],
            "projects": projects,
            "euclidean": [s.projection == "euclidean" for s in specs],
            "annealing": [k == "annealing" for k in kinds],
            "relobralo": [k == "relobralo" for k in kinds],
            "adaptive_alpha": [float(a.get("alpha", 0.0)) for a in adaptive],
            "relobralo_temperature": [float(a.get("temperature", 1.0)) for a in adaptive],
            "lambda_start": [float(a.get("start", 0.0)) for a in adaptive],
        }
        for name, values in flags.items():
            self.register_buffer(name, torch.tensor(values), persistent=False)
        self.warm_starts = [s.projection_warm_start for s in specs]  # epochs before a member projects
        # optimiser steps between an annealing member's λ updates (0: not annealing)
        self.anneal_every = [
            int(a.get("update_every", 0)) if k == "annealing" else 0 for a, k in zip(adaptive, kinds, strict=True)
        ]
        self.expected_rho = [float(a.get("expected_rho", 1.0)) for a in adaptive]  # ReLoBRaLo's E[ρ]
        self.probe_every = min([e for e in self.anneal_every if e > 0] or [DIAGNOSTIC_EVERY])
        self.variants = Variants(
            relobralo=any(k == "relobralo" for k in kinds),
            penalty=any(s.use_penalty for s in specs),
            squared_hinge=any(s.use_penalty and q for s, q in zip(specs, squared, strict=True)),
            second_order=any(s.second_order and (s.use_penalty or s.projection) for s in specs),
            projection=any(projects),
        )

    def step_settings(self, state: dict[str, Tensor]) -> dict[str, Tensor]:
        """The member step's ``(K,)`` settings: these fixed ones and the group's ``state`` (λ, who is active, ...)."""
        fixed = ("use_penalty", "squared_hinge", "second_order", "euclidean", "relobralo", "adaptive_alpha")
        return {**{name: getattr(self, name) for name in (*fixed, "relobralo_temperature", "lambda_start")}, **state}

    def projected_at(self, epoch: int) -> Tensor:
        """(K,) bool: the members that project their predictions in ``epoch`` (past their warm start)."""
        warm = torch.tensor([epoch >= w for w in self.warm_starts])
        return self.projects & warm.to(self.projects.device)
