"""One optimiser step of K stacked members: forward, loss, gradient and Adam, as one function.

``member_step`` is the training step of every run: a single run is a group of one member.
It is written as tensor arithmetic (``torch.func.grad_and_value`` of the summed member losses,
Adam as elementwise updates), so ``torch.compile`` turns it into one graph; where compiling is not
possible the same function runs uncompiled (``MemberStep`` says why, once). Members never mix:
the gradient of the summed losses with respect to member k's weights is member k's own gradient,
and Adam is elementwise, so one Adam over stacked tensors is K independent Adams.

Adam is ``torch.optim.Adam``'s default update (no weight decay, AMSGrad or maximize):
``t += 1``, ``m = lerp(m, g, 1 - β1)``, ``v = β2 v + (1 - β2) g²``,
``p -= lr / (1 - β1^t) · m / (sqrt(v) / sqrt(1 - β2^t) + ε)``, the bias corrections in float64 as
the eager optimiser computes them in Python. A member whose ``active`` flag is off (stopped early,
or failed) is left exactly as it is: parameters, moments and step count.
"""

from __future__ import annotations

import contextlib
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import torch
from torch import Tensor
from torch.func import grad_and_value

from pgnn.modules import losses
from pgnn.modules.lambda_rules import ReLoBRaLo
from pgnn.modules.stacked import stacked_forward
from pgnn.modules.structure import EXTRA_PARAMETERS, residual_weights, structured_pred

# Graphs kept per process: one per group shape (members, the compacted sizes once some stop,
# widths, batch size, which loss variants occur). Dynamo's default of 8 would end a long
# single-process sweep (or the test session) in the uncompiled fallback; raised process-wide
# (never lowered) when a MemberStep compiles, as a context around each call costs ~15 us a step.
_GRAPHS_PER_PROCESS = 128
TERMS = ("mse", "l_imp", "loss")


class CompileFallbackWarning(UserWarning):
    """The compiled member step was asked for but the uncompiled one is used (the message says why)."""


@dataclass(frozen=True)
class Variants:
    """Which loss variants occur among a group's members (static: each combination is its own graph)."""

    penalty: bool  # some member uses L_IMP
    squared_hinge: bool  # some member uses the squared hinge
    second_order: bool  # some member includes uᵀ J̇_c q̇
    projection: bool = False  # some member projects its prediction onto the constraint
    relobralo: bool = False  # some member balances λ with ReLoBRaLo (updated in the step)
    structure: str | None = None  # the group's physics structure (pgnn.modules.structure), None: a plain network


def predictions(params: list[Tensor], batch: dict[str, Tensor], variants: Variants, stats: dict | None) -> Tensor:
    """(K, B, n) standardised q̈ predictions of the stacked members on their minibatches ``batch``.

    A plain network's outputs are its predictions; a structured model's (``variants.structure``)
    outputs go through its structure (``structured_pred``) with the group's ``stats``, its own
    per-member parameters being the last ``EXTRA_PARAMETERS`` of ``params``.
    """
    if variants.structure is None:
        return stacked_forward(params, batch["x"])
    n_net = len(params) - len(EXTRA_PARAMETERS[variants.structure])
    out = stacked_forward(params[:n_net], batch["x"])
    return structured_pred(variants.structure, out, params[n_net:], batch, stats)


def loss_terms(
    pred: Tensor,
    batch: dict[str, Tensor],
    members: dict[str, Tensor],
    y_mean: Tensor,
    y_std: Tensor,
    variants: Variants,
    stats: dict | None = None,
) -> dict[str, Tensor]:
    """Each member's ``mse``, ``l_imp`` and ``loss = mse + λ · l_imp`` (paper Eq. 11): ``(K,)`` each.

    Args:
        pred: (K, B, n) standardised predictions (of the network; a projected member's are projected here).
        batch: (K, B, ...) minibatch per member: ``y`` standardised, ``u``, ``jc``, ``phi``, ``jdot_qd``,
            ``minv_a`` physical.
        members: (K,) per-member settings: ``lambda_imp`` (float), ``use_penalty``, ``squared_hinge``,
            ``second_order``, ``projected``, ``euclidean`` (bool).
        y_mean, y_std: (n,) the targets' standardisation; L_IMP is computed on de-standardised q̈.
        variants: Which variants any member uses (the others are not computed).
        stats: A structured group's statistics (``Normaliser.structure_stats``): a structured model's
            MSE is that of the residual it leaves, scaled per joint (``residual_weights``).
    """
    if variants.projection:
        pred = project(pred, batch, members, y_mean, y_std)
    if variants.structure is not None:  # trained on what the prior misses, scaled per joint by its RMS
        weights = residual_weights(stats)
        mse = losses.mse(pred * weights, batch["y"] * weights)
    else:
        mse = losses.mse(pred, batch["y"])
    if not variants.penalty:
        zero = torch.zeros_like(mse)
        return {"mse": mse, "l_imp": zero, "loss": mse}
    qdd = pred * y_std + y_mean
    s = losses.contact_acceleration(qdd=qdd, u=batch["u"], jc=batch["jc"])
    if variants.second_order:
        s2 = losses.contact_acceleration(qdd=qdd, u=batch["u"], jc=batch["jc"], jdot_qd=batch["jdot_qd"])
        s = torch.where(members["second_order"].unsqueeze(-1), s2, s)
    # An FFNN member's s is replaced by 0 before the penalty: whatever the penalty of its own prediction
    # would evaluate to (even NaN) reaches neither its loss nor, through the gradient, its weights.
    s = torch.where(members["use_penalty"].unsqueeze(-1), s, torch.zeros_like(s))
    l_imp = losses.contact_penalty(s, phi=batch["phi"], penalty="hinge")
    if variants.squared_hinge:
        squared = losses.contact_penalty(s, phi=batch["phi"], penalty="squared_hinge")
        l_imp = torch.where(members["squared_hinge"], squared, l_imp)
    # where, not λ·0: an FFNN member's loss is its MSE alone
    penalised = torch.where(members["use_penalty"], members["lambda_imp"] * l_imp, torch.zeros_like(l_imp))
    if variants.relobralo:  # ReLoBRaLo weights the MSE too (1 for every other member)
        return {"mse": mse, "l_imp": l_imp, "loss": members["mse_weight"] * mse + penalised}
    return {"mse": mse, "l_imp": l_imp, "loss": mse + penalised}


def project(
    pred: Tensor, batch: dict[str, Tensor], members: dict[str, Tensor], y_mean: Tensor, y_std: Tensor
) -> Tensor:
    """Projected members' standardised predictions onto ``s ≥ margin`` (``losses.project_onto_contact``).

    In the mass-matrix metric (direction M⁻¹J_cᵀu) or, for ``euclidean`` members, the Euclidean one
    (J_cᵀu); with ``uᵀJ̇_c q̇`` for second-order members. Other members' predictions are returned
    exactly as given. The mass matrix is the model's own: MuJoCo's (recorded as ``minv_a``) for a
    plain network, the prior's (``minv_jct`` u, with ``model.prior.error``) for a structured model,
    whose batches carry ``minv_jct`` — so a wrong prior is not corrected with the true robot's M.
    """
    qdd = pred * y_std + y_mean
    a = torch.matmul(batch["jc"].transpose(-1, -2), batch["u"].unsqueeze(-1)).squeeze(-1)  # J_cᵀu
    direction = torch.where(members["euclidean"].view(-1, 1, 1), a, losses.mass_direction(batch))
    jdot = torch.where(members["second_order"].view(-1, 1, 1), batch["jdot_qd"], torch.zeros_like(batch["jdot_qd"]))
    projected = losses.project_onto_contact(
        qdd=qdd, u=batch["u"], jc=batch["jc"], phi=batch["phi"], direction=direction, jdot_qd=jdot
    )
    return torch.where(members["projected"].view(-1, 1, 1), (projected - y_mean) / y_std, pred)


def relobralo_step(terms: dict[str, Tensor], members: dict[str, Tensor]) -> None:
    """ReLoBRaLo members' weights and λ after this step's losses (``ReLoBRaLo.update``), in place.

    The first step with L_IMP > 0 sets the reference L(0) (and L(t−1)); steps with L_IMP = 0 leave
    the state as it is. The loss is then w_MSE · L_MSE + λ · L_IMP with λ = ``lambda_start`` · w_IMP
    (``mse_weight`` = w_MSE): the weights as published multiply both terms. (λ = start · w_IMP / w_MSE
    instead blew up when w_MSE neared 0: a 45° run's loss became infinite at epoch 20.)
    """
    losses_now = torch.stack([terms["mse"], terms["l_imp"]], dim=-1).detach()
    weights, last, first = members["relobralo_weights"], members["relobralo_last"], members["relobralo_first"]
    balancing = members["relobralo"] & members["active"] & (losses_now[:, 1] > 0)
    started = first[:, 1] > 0
    begin = balancing & ~started
    update = balancing & started & (last[:, 1] > 0)
    new = ReLoBRaLo.update(
        weights,
        losses=losses_now,
        last=torch.where(last > 0, last, torch.ones_like(last)),
        first=torch.where(first > 0, first, torch.ones_like(first)),
        rho=members["rho"],
        alpha=members["adaptive_alpha"].unsqueeze(-1),
        temperature=members["relobralo_temperature"].unsqueeze(-1),
    )
    weights.copy_(torch.where(update.unsqueeze(-1), new, weights))
    last.copy_(torch.where((update | begin).unsqueeze(-1), losses_now, last))
    first.copy_(torch.where(begin.unsqueeze(-1), losses_now, first))
    members["mse_weight"].copy_(torch.where(members["relobralo"], weights[:, 0], members["mse_weight"]))
    scaled = members["lambda_start"] * weights[:, 1]
    members["lambda_imp"].copy_(torch.where(members["relobralo"], scaled, members["lambda_imp"]))


def member_step(
    params: list[Tensor],
    exp_avgs: list[Tensor],
    exp_avg_sqs: list[Tensor],
    steps: Tensor,
    hyper: Tensor,
    batch: dict[str, Tensor],
    members: dict[str, Tensor],
    y_mean: Tensor,
    y_std: Tensor,
    variants: Variants,
    stats: dict | None = None,
) -> dict[str, Tensor]:
    """One Adam step of every active member on its own minibatch, in place; returns ``loss_terms`` before it.

    Args:
        params, exp_avgs, exp_avg_sqs: The stacked network's parameters (``StackedMLP.parameters()``
            order) and their Adam moments, updated in place.
        steps: (K,) Adam step count per member (float32, as ``torch.optim.Adam``'s ``step``), in place.
        hyper: (4,) float64: lr, β1, β2, ε.
        batch: (K, B, ...) minibatches, one per member.
        members: (K,) settings (see ``loss_terms``) plus ``active`` (bool).
        y_mean, y_std, variants, stats: See ``loss_terms``.
    """

    def total(ps: list[Tensor]) -> tuple[Tensor, dict[str, Tensor]]:
        pred = predictions(ps, batch, variants, stats)
        terms = loss_terms(pred, batch, members, y_mean, y_std, variants, stats)
        return terms["loss"].sum(), terms  # members' gradients stay independent under the sum

    grads, (_, terms) = grad_and_value(total, has_aux=True)(params)
    if variants.relobralo:
        relobralo_step(terms, members)
    lr, beta1, beta2, eps = hyper.unbind()
    active = members["active"]
    t = steps + active.to(steps.dtype)
    n = t.to(torch.float64)
    for p, g, m, v in zip(params, grads, exp_avgs, exp_avg_sqs, strict=True):
        shape = (-1,) + (1,) * (p.ndim - 1)
        on = active.view(shape)
        step_size = (lr / (1 - beta1**n)).to(p.dtype).view(shape)
        bias_correction2_sqrt = (1 - beta2**n).sqrt().to(p.dtype).view(shape)
        m_new = m.lerp(g, (1 - beta1).to(p.dtype))
        v_new = v * beta2.to(p.dtype) + (1 - beta2).to(p.dtype) * g * g
        p_new = p - step_size * m_new / (v_new.sqrt() / bias_correction2_sqrt + eps.to(p.dtype))
        m.copy_(torch.where(on, m_new, m))
        v.copy_(torch.where(on, v_new, v))
        p.copy_(torch.where(on, p_new, p))
    steps.copy_(t)
    return terms


def _root_cause(err: BaseException) -> BaseException:
    inner = getattr(err, "inner_exception", None) or err.__cause__
    return _root_cause(inner) if inner is not None and inner is not err else err


def describe_failure(err: BaseException) -> str:
    """A one-line reason for a failed compilation, naming the underlying error."""
    root = _root_cause(err)
    text = str(root).strip().splitlines()
    return f"{type(root).__name__}: {text[0] if text else ''}".strip().rstrip(":")


@contextlib.contextmanager
def denormals_flushed() -> Iterator[None]:
    """Subnormal floats read and written as zero by this thread's CPU arithmetic, inside the context.

    Adam's moments of a parameter whose gradient has become zero (a ReLU unit that no longer fires)
    decay geometrically through float32's subnormal range (below 1.2e-38), where x86 arithmetic
    takes a microcode assist for every operand: late in a group's training 2-3 % of its moments are
    subnormal, and a 20-member step ran 6-13 % slower for it (docs/performance.md). A subnormal moment
    moves its parameter by less than 1e-30, far below a weight's float32 rounding, so parameters and
    metrics come out bit for bit as with subnormals kept (checked on whole groups; the moments saved
    in a checkpoint hold zeros where they held subnormals). On exit the default, subnormals kept, is
    restored; where the CPU cannot flush them (``torch.set_flush_denormal`` returns False) nothing changes.
    """
    if not torch.set_flush_denormal(True):
        yield
        return
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


class MemberStep:
    """``member_step`` compiled (``torch.compile``, ``fullgraph``, ``dynamic=False``) or, where that
    fails or is switched off, run as it is.

    A minibatch of another size (an epoch's short last one) runs uncompiled: a graph for its shape
    would cost a compilation for one step an epoch. Both compute the same arithmetic.

    Args:
        compile: Try to compile; False runs the plain function.
    """

    def __init__(self, *, compile: bool) -> None:
        self.kind = "eager"
        self.fallback_reason: str | None = None
        self.compile_seconds: float | None = None  # wall time of the first compiled call
        self.compiling_seconds = 0.0  # wall time of every call that compiled a graph (a new group shape)
        self._graphs: set[tuple] = set()
        self._compiled: Callable | None = None
        self._compiled_rows: int | None = None
        if compile:
            try:
                config = torch._dynamo.config
                config.recompile_limit = max(config.recompile_limit, _GRAPHS_PER_PROCESS)
                self._compiled = torch.compile(member_step, dynamic=False, fullgraph=True)
                self.kind = "compiled"
            except Exception as err:  # e.g. torch.compile is not supported on this Python
                self._fall_back(describe_failure(err))

    def _fall_back(self, reason: str) -> None:
        self._compiled = None
        self.kind, self.fallback_reason = "eager", reason
        warnings.warn(
            f"trainer.compile: training on the uncompiled step, the compiled one is not available here ({reason})",
            CompileFallbackWarning,
            stacklevel=3,
        )

    def __call__(self, *args, rows: int) -> dict[str, Tensor]:
        """``member_step(*args)``; ``rows`` is the minibatch size (the graph is compiled for the first one seen)."""
        if self._compiled is not None:
            if self._compiled_rows is None:
                self._compiled_rows = rows
            if rows == self._compiled_rows:
                first = self.compile_seconds is None
                graph = (tuple(args[5]["x"].shape), args[9])  # the minibatches' shape, the variants
                started = time.perf_counter()
                try:  # no_grad: the in-place update is not differentiated (torch.func.grad ignores it)
                    with torch.no_grad():
                        terms = self._compiled(*args)
                except Exception as err:  # the backends' errors have no common base class; nothing was updated
                    self._fall_back(describe_failure(err))
                else:
                    elapsed = time.perf_counter() - started
                    if first:
                        self.compile_seconds = elapsed
                    if graph not in self._graphs:  # dynamic=False: a new shape is a new graph
                        self._graphs.add(graph)
                        self.compiling_seconds += elapsed
                    return terms
        with torch.no_grad():
            return member_step(*args)
