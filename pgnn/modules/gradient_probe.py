"""Gradient probes: ∇θ L_MSE against ∇θ L_IMP of each member on a minibatch, without a step.

Every ``probe_every`` optimiser steps (``MemberSettings``) the group measures the cosine between
the two gradients (the gradient conflict adaptive weighting is about, logged per epoch) and, from
the same gradients, updates its annealing members' λ (``Annealing.update``).
"""

from __future__ import annotations

import torch
from torch import Tensor

from pgnn.modules.lambda_rules import Annealing
from pgnn.modules.member_step import Variants, loss_terms, predictions

DIAGNOSTIC_EVERY = 500  # optimiser steps between gradient probes (cosine of ∇L_MSE and ∇L_IMP; 2 extra backward passes)


def gradient_probe(
    params: list[Tensor],
    batch: dict[str, Tensor],
    members: dict[str, Tensor],
    y_mean: Tensor,
    y_std: Tensor,
    variants: Variants,
    stats: dict | None = None,
) -> dict[str, Tensor]:
    """∇θ L_MSE and ∇θ L_IMP of each member on its minibatch, without a step: ``(K,)`` each of

    ``grad_max_mse`` (max over the member's weights of |∇L_MSE|), ``grad_mean_imp`` (mean of
    |∇L_IMP|; 0 where L_IMP is inactive on the batch) and ``cosine`` (between the two gradients,
    the gradient conflict adaptive weighting is about). Run every ``DIAGNOSTIC_EVERY`` steps
    (two backward passes), uncompiled.
    """

    def term(name: str):
        def f(ps: list[Tensor]) -> Tensor:
            pred = predictions(ps, batch, variants, stats)
            return loss_terms(pred, batch, members, y_mean, y_std, variants, stats)[name].sum()

        return f

    with torch.enable_grad():
        g_mse = torch.func.grad(term("mse"))(params)
        g_imp = torch.func.grad(term("l_imp"))(params)
    k = params[0].shape[0]
    count = sum(g[0].numel() for g in g_mse)
    grad_max = torch.stack([g.abs().reshape(k, -1).amax(1) for g in g_mse]).amax(0)
    grad_mean = torch.stack([g.abs().reshape(k, -1).sum(1) for g in g_imp]).sum(0) / count
    dot = torch.stack([(a * b).reshape(k, -1).sum(1) for a, b in zip(g_mse, g_imp, strict=True)]).sum(0)
    norm_mse = torch.stack([(a * a).reshape(k, -1).sum(1) for a in g_mse]).sum(0).sqrt()
    norm_imp = torch.stack([(b * b).reshape(k, -1).sum(1) for b in g_imp]).sum(0).sqrt()
    cosine = dot / (norm_mse * norm_imp).clamp(min=torch.finfo(dot.dtype).tiny)
    return {"grad_max_mse": grad_max.detach(), "grad_mean_imp": grad_mean.detach(), "cosine": cosine.detach()}


def active_cosine(stats: dict[str, Tensor], members: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
    """``(K,)`` each: the probe's cosine where it counts (an active penalised member with L_IMP active
    on the batch; 0 elsewhere) and 1/0 of whether it counts."""
    valid = (stats["grad_mean_imp"] > 0) & members["active"] & members["use_penalty"]
    cosine = torch.where(valid, stats["cosine"], torch.zeros_like(stats["cosine"]))
    return cosine, valid.to(cosine.dtype)


def anneal(stats: dict[str, Tensor], members: dict[str, Tensor], *, due: Tensor) -> None:
    """The annealing update of ``members["lambda_imp"]`` from a probe's ``stats``, in place, where ``due``
    (a ``(K,)`` bool: annealing members at their update step) and the member is active."""
    lam = members["lambda_imp"]
    updated = Annealing.update(
        lam,
        grad_max_mse=stats["grad_max_mse"],
        grad_mean_imp=stats["grad_mean_imp"],
        alpha=members["adaptive_alpha"],
    )
    lam.copy_(torch.where(due & members["active"], updated, lam))
