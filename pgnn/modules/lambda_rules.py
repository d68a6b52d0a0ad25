"""λ_IMP rules: the schedules (pure: epoch -> λ) and the adaptive update rules (Annealing, ReLoBRaLo).

A new schedule is one small class here with ``__call__(epoch) -> float`` and one YAML file in
``conf/lambda_schedule/`` whose ``_target_`` points at it. Each member of ``pgnn.modules.member_group.MemberGroup``
applies its schedule at the start of every epoch; an adaptive rule's ``update`` is applied by the member step itself
(``pgnn.modules.member_step``, ``pgnn.modules.member_group``).

The constructors' errors name the config key, ``lambda_schedule.<parameter>``, and the value as given;
``pgnn.training.checks.build_schedule`` names the key the user set instead where the parameter is an
interpolation (``value: ${lambda_imp}`` names ``lambda_imp``).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import torch
from torch import Tensor

from pgnn.errors import ConfigError


def _float(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ConfigError(f"lambda_schedule.{name} = {value!r} is invalid: must be a number")
    return float(value)


def _check_non_negative(name: str, value: float) -> float:
    number = _float(name, value)
    if not math.isfinite(number) or number < 0:
        raise ConfigError(f"lambda_schedule.{name} = {value!r} is invalid: must be a finite number >= 0")
    return number


def _check_count(name: str, value: int) -> int:
    number = _float(name, value)
    if not number.is_integer() or number < 0:
        raise ConfigError(f"lambda_schedule.{name} = {value!r} is invalid: must be an integer >= 0 (epochs)")
    return int(number)


class Constant:
    """λ(e) = value (paper: 50, fixed throughout)."""

    def __init__(self, *, value: float = 50.0) -> None:
        self.value = _check_non_negative("value", value)

    def __call__(self, epoch: int) -> float:
        return self.value


class Warm:
    """Warm start (Elhamod et al.): λ(e) = max(floor, start * gamma^e), high early and decaying to a floor."""

    def __init__(self, *, start: float = 500.0, floor: float = 50.0, gamma: float = 0.9) -> None:
        self.start = _check_non_negative("start", start)
        self.floor = _check_non_negative("floor", floor)
        self.gamma = _float("gamma", gamma)
        if not 0 < self.gamma <= 1:
            raise ConfigError(f"lambda_schedule.gamma = {gamma!r} is invalid: must be in (0, 1]")
        if self.floor > self.start:
            raise ConfigError(
                f"lambda_schedule.floor = {floor!r} is invalid: must be <= lambda_schedule.start = {start!r}"
            )

    def __call__(self, epoch: int) -> float:
        return max(self.floor, self.start * self.gamma**epoch)


class Cold:
    """Cold start: λ = 0 for ``off_epochs`` epochs, then a linear ramp over ``ramp_epochs`` up to ``value``."""

    def __init__(self, *, value: float = 50.0, off_epochs: int = 10, ramp_epochs: int = 10) -> None:
        self.value = _check_non_negative("value", value)
        self.off_epochs = _check_count("off_epochs", off_epochs)
        self.ramp_epochs = _check_count("ramp_epochs", ramp_epochs)

    def __call__(self, epoch: int) -> float:
        if epoch < self.off_epochs:
            return 0.0
        if self.ramp_epochs == 0:
            return self.value
        return self.value * min(1.0, (epoch - self.off_epochs + 1) / self.ramp_epochs)


class Annealing:
    """Learning-rate annealing (Wang, Teng & Perdikaris 2021, "Understanding and mitigating gradient
    flow pathologies in physics-informed neural networks", SIAM J. Sci. Comput., Algorithm 1).

    Every ``update_every`` optimiser steps, on that step's minibatch:
    λ̂ = max over weights |∇θ L_MSE| / mean over weights |∇θ L_IMP|, then λ ← (1 − α) λ + α λ̂
    (α = 0.1 in the paper). Skipped where L_IMP is inactive on the minibatch (its gradient is 0).
    The denominator is the unweighted |∇θ L_IMP| as in the paper's algorithm (with |∇θ(λ L_IMP)|
    the rule would settle at the square root of the gradient ratio instead of the ratio).
    λ starts at ``start`` (``lambda_imp``); ``__call__`` gives it for epoch 0, after that λ is the
    member's own state (in its checkpoints).
    """

    adaptive = "annealing"

    def __init__(self, *, start: float = 50.0, alpha: float = 0.1, update_every: int = 100) -> None:
        self.start = _check_non_negative("start", start)
        self.alpha = _float("alpha", alpha)
        if not 0 < self.alpha <= 1:
            raise ConfigError(f"lambda_schedule.alpha = {alpha!r} is invalid: must be in (0, 1]")
        self.update_every = _check_count("update_every", update_every)
        if self.update_every < 1:
            raise ConfigError(f"lambda_schedule.update_every = {update_every!r} is invalid: must be >= 1")

    def __call__(self, epoch: int) -> float:
        return self.start

    @staticmethod
    def update(lam: Tensor, *, grad_max_mse: Tensor, grad_mean_imp: Tensor, alpha: Tensor | float) -> Tensor:
        """λ after one annealing update (elementwise over members); unchanged where ``grad_mean_imp`` is 0."""
        active = grad_mean_imp > 0
        target = grad_max_mse / torch.where(active, grad_mean_imp, torch.ones_like(grad_mean_imp))
        return torch.where(active, (1 - alpha) * lam + alpha * target, lam)


class ReLoBRaLo:
    """Relative loss balancing with random lookback (Bischof & Kraus 2021, "Multi-objective loss
    balancing for physics-informed deep learning", arXiv:2110.09813, Eqs. 11-13; their defaults
    α = 0.999, T = 0.1, E[ρ] = 0.99 of the authors' code).

    For the m = 2 terms (L_MSE, L_IMP) at every step t, with
    bal(t, t') = m · softmax_i(L_i(t) / (T · L_i(t'))):
    w(t) = α (ρ w(t−1) + (1 − ρ) bal(t, 0)) + (1 − α) bal(t, t−1), ρ ~ Bernoulli(E[ρ]).
    The loss is w_MSE · L_MSE + λ · L_IMP with λ = ``start`` · w_IMP: the weights multiply both terms
    as published, ``start`` (``lambda_imp``) scales L_IMP (ReLoBRaLo itself has no scale). Logged λ
    is ``start`` · w_IMP. Steps where L_IMP is 0
    now or at the lookback (no violating contact sample) leave the weights as they are; the first
    step with L_IMP > 0 is the reference L(0).
    """

    adaptive = "relobralo"

    def __init__(
        self, *, start: float = 50.0, alpha: float = 0.999, temperature: float = 0.1, expected_rho: float = 0.99
    ) -> None:
        self.start = _check_non_negative("start", start)
        self.alpha = _float("alpha", alpha)
        self.temperature = _float("temperature", temperature)
        self.expected_rho = _float("expected_rho", expected_rho)
        for name, value in (("alpha", alpha), ("expected_rho", expected_rho)):
            if not 0 <= value <= 1:
                raise ConfigError(f"lambda_schedule.{name} = {value!r} is invalid: must be in [0, 1]")
        if not self.temperature > 0:
            raise ConfigError(f"lambda_schedule.temperature = {temperature!r} is invalid: must be > 0")

    def __call__(self, epoch: int) -> float:
        return self.start

    @staticmethod
    def lookback_draws(
        seeds: Sequence[int], expected_rho: Sequence[float], *, epoch: int, block: int, n_steps: int
    ) -> Tensor:
        """(steps, K) the Bernoulli(E[ρ]) draws of one block of ``n_steps`` steps, each member's from its own seed.

        Seeded by (member seed, epoch, block), so a member draws what it would alone, and a resumed
        run what an uninterrupted one would.
        """
        draws = []
        for seed, p in zip(seeds, expected_rho, strict=True):
            g = torch.Generator().manual_seed(hash((seed, epoch, block)) % (2**63))
            draws.append(torch.bernoulli(torch.full((n_steps,), p), generator=g))
        return torch.stack(draws, dim=1)

    @staticmethod
    def update(
        weights: Tensor,
        *,
        losses: Tensor,
        last: Tensor,
        first: Tensor,
        rho: Tensor,
        alpha: Tensor | float,
        temperature: Tensor | float,
    ) -> Tensor:
        """The weights after one step (Eq. 13), ``(..., 2)`` each; ``rho`` ``(...)`` of 0/1 draws."""

        def balance(now: Tensor, then: Tensor) -> Tensor:
            return now.shape[-1] * torch.softmax(now / (temperature * then), dim=-1)

        rho = rho.unsqueeze(-1)
        history = rho * weights + (1 - rho) * balance(losses, first)
        return alpha * history + (1 - alpha) * balance(losses, last)
