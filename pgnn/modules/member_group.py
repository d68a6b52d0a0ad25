"""The LightningModule that trains K runs at once as one stacked model (a single run is K = 1).

Members share the training data, the network's architecture, batch size and Adam's settings, and
differ in what ``MemberSpec`` holds: their initial weights (each member's net is made under its own
seed), their minibatches (``MemberBatches``, shuffled by each member's seed), FFNN or PGNN, the
penalty's kind and order, and λ (``LambdaSchedules`` sets it per member each epoch). Every
optimiser step is ``member_step``: all members' forward passes, losses, gradients and Adam updates
at once, compiled where possible. A member that is not ``active`` (stopped early, or failed) no
longer changes. ``pgnn.callbacks.members.Members`` decides that, per member, and writes each
member's checkpoints in ``DynamicsModule``'s format.

Metrics are kept per member: summed on the device through an epoch and read once at its end.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import lightning.pytorch as L
import torch
from torch import Tensor

from pgnn.callbacks.lambda_schedule import Annealing
from pgnn.modules import losses
from pgnn.modules.member_step import TERMS, MemberStep, Variants, gradient_probe, project
from pgnn.modules.networks import MLP
from pgnn.modules.normaliser import Normaliser
from pgnn.modules.stacked import StackedMLP

# The member step is the optimiser (configure_optimizers returns None on purpose): Lightning's notice says nothing.
warnings.filterwarnings("ignore", message=r"`LightningModule.configure_optimizers` returned `None`")

PROJECTIONS = (None, "mass", "euclidean")
# Per-member state beyond the network and Adam, kept in each member's checkpoint (member_buffers)
MEMBER_BUFFERS = ("lambda_imp", "mse_weight", "relobralo_weights", "relobralo_last", "relobralo_first")
STATEFUL_SETTINGS = MEMBER_BUFFERS  # settings the member step updates in place
DIAGNOSTIC_EVERY = 500  # optimiser steps between gradient probes (cosine of ∇L_MSE and ∇L_IMP; 2 extra backward passes)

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
        adaptive: An adaptive λ (``pgnn.callbacks.lambda_schedule.Annealing`` or ``ReLoBRaLo``):
            ``{"kind": ..., "start", "alpha", ...}``; None: λ follows the member's schedule.
        seed: The member's seed (its ReLoBRaLo lookback draws are seeded from it).
        hparams: The member's ``hyper_parameters`` in its checkpoints (see ``DynamicsModule``).
    """

    use_penalty: bool
    penalty: str = "hinge"
    second_order: bool = False
    projection: str | None = None
    projection_warm_start: int = 0
    adaptive: dict | None = None  # {"kind": "annealing" | "relobralo", its settings}: an adaptive λ
    seed: int = 0  # the member's seed (ReLoBRaLo's lookback draws)
    hparams: dict = field(default_factory=dict)


@dataclass(frozen=True)
class AdamSettings:
    """``torch.optim.Adam``'s lr, betas and eps (the group's optimiser)."""

    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8

    def param_group(self) -> dict:
        """A ``torch.optim.Adam`` param group of these settings (for the members' checkpoints)."""
        return {
            "lr": self.lr,
            "betas": self.betas,
            "eps": self.eps,
            "weight_decay": 0,
            "amsgrad": False,
            "maximize": False,
            "foreach": None,
            "capturable": False,
            "differentiable": False,
            "fused": None,
        }


class MemberGroup(L.LightningModule):
    """K forward-dynamics models trained together; member ``k`` trains as its run alone would.

    Args:
        nets: Each member's initial network (made under the member's seed); all of one architecture.
        specs: Each member's settings.
        adam: The optimiser's settings.
        batch_size: Samples per optimiser step (paper: 16); a block is cut into slices of it.
        compile_step: Compile the member step (one warning and the uncompiled step where not possible).
    """

    MEMBER_BUFFERS = MEMBER_BUFFERS

    def __init__(
        self,
        *,
        nets: Sequence[MLP],
        specs: Sequence[MemberSpec],
        adam: AdamSettings,
        batch_size: int = 16,
        compile_step: bool = True,
    ) -> None:
        super().__init__()
        if len(nets) != len(specs):
            raise ValueError(f"{len(nets)} networks for {len(specs)} members")
        for spec in specs:
            if spec.penalty not in losses.PENALTIES:
                raise ValueError(f"penalty = {spec.penalty!r} is not one of {losses.PENALTIES}")
        self.automatic_optimization = False
        self.k = len(specs)
        self.specs = list(specs)
        self.adam = adam
        self.batch_size = int(batch_size)
        self.net = StackedMLP(nets)
        self.normaliser = Normaliser(self.net.in_dim, self.net.out_dim)
        self._names = [name for name, _ in self.net.named_parameters()]
        for name, p in self.net.named_parameters():
            self.register_buffer(f"exp_avg_{name}", torch.zeros_like(p))
            self.register_buffer(f"exp_avg_sq_{name}", torch.zeros_like(p))
        self.register_buffer("adam_step", torch.zeros(self.k))  # float32, as torch.optim.Adam's step
        # λ: set by the schedules each epoch, or the member's own (adaptive): kept in checkpoints
        self.register_buffer("lambda_imp", torch.zeros(self.k))
        self.register_buffer("relobralo_weights", torch.ones(self.k, 2))  # ReLoBRaLo's (w_MSE, w_IMP)
        self.register_buffer("mse_weight", torch.ones(self.k))  # w_MSE of a ReLoBRaLo member, else 1
        self.register_buffer("relobralo_last", torch.zeros(self.k, 2))  # L(t-1); 0: none yet
        self.register_buffer("relobralo_first", torch.zeros(self.k, 2))  # L(0); 0: none yet
        # Settings come from the configs, not from checkpoints: not persistent.
        self.register_buffer("use_penalty", torch.tensor([s.use_penalty for s in specs]), persistent=False)
        squared = [s.penalty == "squared_hinge" for s in specs]
        self.register_buffer("squared_hinge", torch.tensor(squared), persistent=False)
        self.register_buffer("second_order", torch.tensor([s.second_order for s in specs]), persistent=False)
        self.register_buffer("active", torch.ones(self.k, dtype=torch.bool), persistent=False)
        for spec in specs:
            if spec.projection not in PROJECTIONS:
                raise ValueError(f"projection = {spec.projection!r} is not one of {PROJECTIONS}")
        projects = [s.projection is not None for s in specs]
        self.register_buffer("projects", torch.tensor(projects), persistent=False)  # the member is projected
        self.register_buffer("projected", torch.tensor(projects), persistent=False)  # and is so this epoch
        self.register_buffer("euclidean", torch.tensor([s.projection == "euclidean" for s in specs]), persistent=False)
        kinds = [(s.adaptive or {}).get("kind") if s.use_penalty else None for s in specs]
        for kind in kinds:
            if kind not in (None, "annealing", "relobralo"):
                raise ValueError(f"adaptive kind {kind!r} is not annealing or relobralo")
        settings = [s.adaptive or {} for s in specs]
        self.register_buffer("annealing", torch.tensor([k == "annealing" for k in kinds]), persistent=False)
        self.register_buffer("relobralo", torch.tensor([k == "relobralo" for k in kinds]), persistent=False)
        self.register_buffer(
            "adaptive_alpha", torch.tensor([float(a.get("alpha", 0.0)) for a in settings]), persistent=False
        )
        self.register_buffer(
            "relobralo_temperature",
            torch.tensor([float(a.get("temperature", 1.0)) for a in settings]),
            persistent=False,
        )
        self.register_buffer(
            "lambda_start", torch.tensor([float(a.get("start", 0.0)) for a in settings]), persistent=False
        )
        self._anneal_every = [
            int(a.get("update_every", 0)) if k == "annealing" else 0 for a, k in zip(settings, kinds, strict=True)
        ]
        self._rho = [float(a.get("expected_rho", 1.0)) for a in settings]
        self._probe_every = min([e for e in self._anneal_every if e > 0] or [DIAGNOSTIC_EVERY])
        self.variants = Variants(
            relobralo=any(k == "relobralo" for k in kinds),
            penalty=any(s.use_penalty for s in specs),
            squared_hinge=any(s.use_penalty and q for s, q in zip(specs, squared, strict=True)),
            second_order=any(s.second_order and (s.use_penalty or s.projection) for s in specs),
            projection=any(projects),
        )
        self.compile_step = bool(compile_step)
        self.step = MemberStep(compile=False)
        self._lambda_values: list[float] | None = None
        self._hyper: Tensor | None = None
        self._sums: dict[str, Tensor] = {}
        self._compact: Tensor | None = None
        self._steps_done = 0
        self._bad_step: Tensor | None = None
        self._epoch_steps = 0
        self._train_rows = 0
        self._test_batches: list[dict[str, Tensor]] = []
        self.val_metrics: list[dict[str, float]] = [{} for _ in specs]  # of the last validation
        self.test_outputs: list[dict[str, Tensor]] = []  # per member, at test end: predictions + batch fields
        self.test_metrics: list[dict] = []

    # ---- members ------------------------------------------------------------------------------

    def set_lambdas(self, values: Sequence[float | None]) -> None:
        """Each member's λ for the coming steps; None keeps a member's own (an adaptive λ after its first epoch).

        A host -> device copy only when a value changed.
        """
        values = [None if v is None else float(v) for v in values]
        if values != self._lambda_values:
            given = torch.tensor([0.0 if v is None else v for v in values], dtype=self.lambda_imp.dtype)
            keep = torch.tensor([v is None for v in values])
            self.lambda_imp.copy_(
                torch.where(keep.to(self.lambda_imp.device), self.lambda_imp, given.to(self.lambda_imp.device))
            )
            self._lambda_values = values

    def lambdas(self) -> list[float]:
        """Each member's current λ (one device -> host copy)."""
        return self.lambda_imp.tolist()

    def member_settings(self) -> dict[str, Tensor]:
        return {
            "lambda_imp": self.lambda_imp,
            "use_penalty": self.use_penalty,
            "squared_hinge": self.squared_hinge,
            "second_order": self.second_order,
            "projected": self.projected,
            "euclidean": self.euclidean,
            "active": self.active,
            "relobralo": self.relobralo,
            "adaptive_alpha": self.adaptive_alpha,
            "relobralo_temperature": self.relobralo_temperature,
            "lambda_start": self.lambda_start,
            "mse_weight": self.mse_weight,
            "relobralo_weights": self.relobralo_weights,
            "relobralo_last": self.relobralo_last,
            "relobralo_first": self.relobralo_first,
        }

    def member_state(self, k: int) -> tuple[dict[str, Tensor], dict]:
        """Member ``k`` as a ``DynamicsModule`` ``state_dict`` and a ``torch.optim.Adam`` ``state_dict``."""
        state = {f"net.{key}": value for key, value in self.net.member_state_dict(k).items()}
        state.update({f"normaliser.{key}": value.clone() for key, value in self.normaliser.state_dict().items()})
        adam_state = {}
        for index, (stacked, _) in enumerate(self.net.member_parameter_names()):
            adam_state[index] = {
                "step": self.adam_step[k].detach().cpu().clone(),
                "exp_avg": self.net.member_layout(stacked, getattr(self, f"exp_avg_{stacked}")[k]).clone(),
                "exp_avg_sq": self.net.member_layout(stacked, getattr(self, f"exp_avg_sq_{stacked}")[k]).clone(),
            }
        group = {**self.adam.param_group(), "params": list(adam_state)}
        return state, {"state": adam_state, "param_groups": [group]}

    @torch.no_grad()
    def load_member_weights(self, k: int, state: dict[str, Tensor]) -> None:
        """Set member ``k``'s network from a ``DynamicsModule`` ``state_dict`` (``net.*`` keys)."""
        self.net.load_member_state_dict(k, {key[4:]: v for key, v in state.items() if key.startswith("net.")})

    def configure_optimizers(self) -> None:
        return None  # the member step is the optimiser: its Adam state is in this module's buffers

    def forward(self, x: Tensor) -> Tensor:
        """Standardised ``x: (B, 25)`` or ``(K, B, 25)`` -> standardised ``q̈: (K, B, 7)``."""
        return self.net(x)

    # ---- training -----------------------------------------------------------------------------

    def on_fit_start(self) -> None:
        self.step = MemberStep(compile=self.compile_step)

    def on_train_start(self) -> None:
        self._steps_done = int(self.adam_step.max())  # optimiser steps taken (of a resumed run too)

    def on_train_epoch_start(self) -> None:
        self._train_rows = 0
        self._epoch_steps = 0
        self._bad_step = None
        self._compact = self._compaction()
        warm = torch.tensor([self.current_epoch >= s.projection_warm_start for s in self.specs])
        self.projected.copy_(self.projects & warm.to(self.projects.device))

    def _compaction(self) -> Tensor | None:
        """The members this epoch steps: the active ones, padded with stopped ones to a power of two.

        Once members have stopped, stepping only the active ones saves their share of the work; the
        power of two bounds the graphs compiled over a group's life (K, then 2^j for j < log2 K).
        None: step all K (nothing to save). The padding members are inactive: they do not change.
        """
        active = self.active.tolist()
        n = sum(active)
        size = 1 << max(n - 1, 0).bit_length()  # the smallest power of two >= n
        if n == 0 or size >= self.k:
            return None
        chosen = [k for k in range(self.k) if active[k]] + [k for k in range(self.k) if not active[k]][: size - n]
        return torch.tensor(chosen, device=self.active.device)

    def training_step(self, block: dict[str, Tensor], block_idx: int) -> None:
        """Optimiser steps on consecutive ``batch_size`` slices of ``block`` (``(K, rows, ...)``, one block per member).

        A block holds several minibatches so that Lightning's per-step bookkeeping runs once per
        block; the sequence of minibatches and updates is the same as feeding them one by one.
        Only this epoch's ``_compaction`` of the members is stepped (all of them until some stop).
        Every ``_probe_every`` steps a gradient probe measures ∇L_MSE against ∇L_IMP (the cosine,
        and the annealing members' λ update) before the step.
        """
        full_settings = self.member_settings()
        settings = dict(full_settings)
        params = [getattr(self.net, name) for name in self._names]
        exp_avgs = [getattr(self, f"exp_avg_{name}") for name in self._names]
        exp_avg_sqs = [getattr(self, f"exp_avg_sq_{name}") for name in self._names]
        steps = self.adam_step
        rows = block["x"].shape[1]
        n_steps = -(-rows // self.batch_size)
        rho = self._lookback_draws(block_idx, n_steps) if self.variants.relobralo else None
        chosen = self._compact
        if chosen is not None:  # copies of the chosen members' slices, written back after the block
            block = {k: v.index_select(0, chosen) for k, v in block.items()}
            settings = {k: v.index_select(0, chosen) for k, v in settings.items()}
            full = (params, exp_avgs, exp_avg_sqs, [steps])
            params, exp_avgs, exp_avg_sqs = ([t.detach().index_select(0, chosen) for t in ts] for ts in full[:3])
            steps = steps.index_select(0, chosen)
            rho = rho.index_select(1, chosen) if rho is not None else None
        hyper = self._hyper_tensor()
        y_mean, y_std = self.normaliser.y_mean, self.normaliser.y_std
        collected: dict[str, list[Tensor]] = {key: [] for key in TERMS}
        sizes = []
        for i, start in enumerate(range(0, rows, self.batch_size)):
            batch = {k: v[:, start : start + self.batch_size].contiguous() for k, v in block.items()}
            n = batch["x"].shape[1]
            step_settings = settings if rho is None else {**settings, "rho": rho[i]}
            self._steps_done += 1
            if self.variants.penalty and self._steps_done % self._probe_every == 0:
                self._probe(params, batch, step_settings, chosen)
            args = (params, exp_avgs, exp_avg_sqs, steps, hyper, batch, step_settings)
            terms = self.step(*args, y_mean, y_std, self.variants, rows=n)
            for key in TERMS:
                collected[key].append(terms[key])
            sizes.append(n)
        stacked = {key: torch.stack(values) for key, values in collected.items()}  # (steps, K or chosen)
        active = settings["active"]
        if chosen is not None:
            with torch.no_grad():
                for targets, sources in zip(full, (params, exp_avgs, exp_avg_sqs, [steps]), strict=True):
                    for target, source in zip(targets, sources, strict=True):
                        target.index_copy_(0, chosen, source)
                for key in STATEFUL_SETTINGS:
                    full_settings[key].index_copy_(0, chosen, settings[key])
            for key, values in stacked.items():
                stacked[key] = values.new_zeros(values.shape[0], self.k).index_copy_(1, chosen, values)
            active = self.active
        weights = torch.tensor(sizes, dtype=block["x"].dtype, device=block["x"].device).unsqueeze(1)
        for key, values in stacked.items():
            self._add(f"train/{key}", (values * weights).sum(0))
        self._train_rows += rows
        self._flag_non_finite(stacked["loss"], active)
        self._epoch_steps += len(sizes)

    def _lookback_draws(self, block_idx: int, n_steps: int) -> Tensor:
        """(steps, K) ReLoBRaLo's Bernoulli(E[ρ]) draws of this block, each member's from its own seed.

        Seeded by (member seed, epoch, block), so a member draws what it would alone, and a resumed
        run what an uninterrupted one would.
        """
        draws = []
        for spec, p in zip(self.specs, self._rho, strict=True):
            g = torch.Generator().manual_seed(hash((spec.seed, self.current_epoch, block_idx)) % (2**63))
            draws.append(torch.bernoulli(torch.full((n_steps,), p), generator=g))
        return torch.stack(draws, dim=1).to(self.lambda_imp.device)

    def _probe(self, params: list[Tensor], batch: dict[str, Tensor], settings: dict[str, Tensor], chosen) -> None:
        """∇L_MSE and ∇L_IMP of every stepped member on this minibatch: their cosine (logged per epoch)
        and the annealing update of the annealing members' λ (``Annealing.update``), on the device.

        ``settings`` are the stepped members' (all, or this epoch's ``chosen``); their λ is updated.
        """
        stats = gradient_probe(params, batch, settings, self.normaliser.y_mean, self.normaliser.y_std, self.variants)
        valid = (stats["grad_mean_imp"] > 0) & settings["active"] & settings["use_penalty"]
        cosine = torch.where(valid, stats["cosine"], torch.zeros_like(stats["cosine"]))
        count = valid.to(cosine.dtype)
        if chosen is not None:
            cosine, count = (v.new_zeros(self.k).index_copy_(0, chosen, v) for v in (cosine, count))
        self._add("probe/cosine", cosine)
        self._add("probe/count", count)
        due = [every > 0 and self._steps_done % every == 0 for every in self._anneal_every]
        if any(due):
            due = torch.tensor(due, device=valid.device)
            if chosen is not None:
                due = due.index_select(0, chosen)
            annealing = self.annealing if chosen is None else self.annealing.index_select(0, chosen)
            lam = settings["lambda_imp"]
            updated = Annealing.update(
                lam,
                grad_max_mse=stats["grad_max_mse"],
                grad_mean_imp=stats["grad_mean_imp"],
                alpha=settings["adaptive_alpha"],
            )
            lam.copy_(torch.where(due & annealing & settings["active"], updated, lam))

    def _hyper_tensor(self) -> Tensor:
        if self._hyper is None or self._hyper.device != self.adam_step.device:
            values = (self.adam.lr, *self.adam.betas, self.adam.eps)
            self._hyper = torch.tensor(values, dtype=torch.float64, device=self.adam_step.device)
        return self._hyper

    def _flag_non_finite(self, step_losses: Tensor, active: Tensor) -> None:
        """Remember (on the device) each member's first step of the epoch whose loss is not finite."""
        bad = ~torch.isfinite(step_losses) & active
        first = torch.where(bad.any(0), bad.to(torch.int64).argmax(0) + self._epoch_steps, -1)
        if self._bad_step is None:
            self._bad_step = torch.full((self.k,), -1, dtype=torch.long, device=step_losses.device)
        self._bad_step = torch.where(self._bad_step < 0, first, self._bad_step)

    def take_train_metrics(self) -> tuple[list[dict[str, float]], list[int | None]]:
        """This epoch's per-member training metrics and the first non-finite step of each (None: none).

        Called once at the end of an epoch (one host sync).
        """
        sums = self._take("train/")
        n = max(self._train_rows, 1)
        means = {key: (value / n).tolist() for key, value in sums.items()} if sums else {}
        bad = self._bad_step.tolist() if self._bad_step is not None else [-1] * self.k
        self._bad_step = None
        lambdas = self.lambdas()
        probes = self._take("probe/")
        cosines = (probes["cosine"] / probes["count"].clamp(min=1)).tolist() if probes else [None] * self.k
        counted = probes["count"].tolist() if probes else [0] * self.k
        metrics = []
        for k, spec in enumerate(self.specs):
            m = {"train/mse": means["mse"][k], "train/loss": means["loss"][k]} if means else {}
            if spec.use_penalty and means:
                m.update({"train/l_imp": means["l_imp"][k], "train/lambda": lambdas[k]})
                if counted[k]:  # mean over this epoch's probes where L_IMP was active
                    m["train/grad_cosine"] = cosines[k]
            metrics.append(m)
        return metrics, [b if b >= 0 else None for b in bad]

    @property
    def steps_per_epoch(self) -> int:
        return self._epoch_steps

    # ---- accumulation ---------------------------------------------------------------------------

    def _add(self, key: str, value: Tensor) -> None:
        value = value.detach()
        self._sums[key] = self._sums[key] + value if key in self._sums else value.clone()

    def _take(self, prefix: str) -> dict[str, Tensor]:
        out = {k[len(prefix) :]: v for k, v in self._sums.items() if k.startswith(prefix)}
        for k in out:
            del self._sums[prefix + k]
        return out

    def _constraint(self, batch: dict[str, Tensor], pred: Tensor) -> Tensor:
        """(K, B) ``s`` of each member's prediction, with ``uᵀ J̇_c q̇`` for second-order members."""
        qdd = self.normaliser.denormalise_y(pred)
        k = pred.shape[0]
        u, jc = batch["u"].expand(k, *batch["u"].shape), batch["jc"].expand(k, *batch["jc"].shape)
        s = losses.contact_acceleration(qdd=qdd, u=u, jc=jc)
        if bool(self.second_order.any()):
            jdot = batch["jdot_qd"].expand(k, *batch["jdot_qd"].shape)
            s2 = losses.contact_acceleration(qdd=qdd, u=u, jc=jc, jdot_qd=jdot)
            s = torch.where(self.second_order.unsqueeze(-1), s2, s)
        return s

    # ---- validation and test ----------------------------------------------------------------------

    def _predict(self, batch: dict[str, Tensor], projected: Tensor) -> Tensor:
        """(K, B, n) standardised predictions of every member on a shared batch, projected where ``projected``."""
        pred = self(batch["x"])
        if not bool(projected.any()):
            return pred
        shared = {key: batch[key].expand(self.k, *batch[key].shape) for key in ("u", "jc", "phi", "jdot_qd", "minv_a")}
        settings = {**self.member_settings(), "projected": projected}
        return project(pred, shared, settings, self.normaliser.y_mean, self.normaliser.y_std)

    def validation_step(self, batch: dict[str, Tensor], batch_idx: int) -> None:
        pred = self._predict(batch, self.projected)  # (K, B, n), as trained this epoch
        err = (pred - batch["y"]) ** 2
        self._add("val/sq", err.sum(dim=(1, 2)))
        self._add("val/count", torch.full((), float(err[0].numel()), device=err.device))
        phi = batch["phi"].expand(pred.shape[0], -1)
        self._add("val/viol", losses.violation_sums(self._constraint(batch, pred), phi=phi))

    def on_validation_epoch_end(self) -> None:
        sums = self._take("val/")
        if not sums:
            return
        n_contact, n_violating, relu_sum = sums["viol"].unbind(-1)
        denom = n_contact.clamp(min=1)
        mse = (sums["sq"] / sums["count"]).tolist()
        l_imp = (relu_sum / denom).tolist()
        rate = (n_violating / denom).tolist()
        self.val_metrics = [
            {"val/mse": mse[k], "val/l_imp": l_imp[k], "val/violation_rate": rate[k]} for k in range(self.k)
        ]

    def on_test_epoch_start(self) -> None:
        self._test_batches = []

    def test_step(self, batch: dict[str, Tensor], batch_idx: int) -> None:
        self._test_batches.append({**batch, "pred": self._predict(batch, self.projects).detach()})

    def on_test_epoch_end(self) -> None:
        keys = [k for k in self._test_batches[0] if k != "pred"]
        shared = {k: torch.cat([b[k] for b in self._test_batches]) for k in keys}
        preds = torch.cat([b["pred"] for b in self._test_batches], dim=1)  # (K, N, n)
        self._test_batches = []
        qdd_true = self.normaliser.denormalise_y(shared["y"])
        self.test_outputs, self.test_metrics = [], []
        for k, spec in enumerate(self.specs):
            qdd_pred = self.normaliser.denormalise_y(preds[k])
            out = {**shared, "pred": preds[k], "qdd_pred": qdd_pred, "qdd_true": qdd_true}
            order = spec.second_order
            metrics = score_predictions(out, second_order=order)
            metrics["per_env"] = {
                int(env): score_predictions({key: v[out["env"] == env] for key, v in out.items()}, second_order=order)
                for env in out["env"].unique().tolist()
            }
            self.test_outputs.append(out)
            self.test_metrics.append(metrics)


def score_predictions(out: dict[str, Tensor], *, second_order: bool) -> dict:
    """Test metrics of one model on a test set (all of it, or one environment's part).

    Args:
        out: ``pred``/``y`` (N, n) standardised, ``qdd_pred``/``qdd_true`` (N, n) rad/s², ``phi``, ``u``,
            ``jc``, ``jdot_qd``, ``traj`` of each sample.
        second_order: Whether violations include ``uᵀ J̇_c q̇`` (as the model's constraint does).

    Returns:
        ``mse`` (the paper's metric: standardised with the training statistics, mean over test
        trajectories of each trajectory's mean), its pooled, contact and free parts and per joint;
        ``mse_phys`` (rad²/s⁴, mean over joints, pooled) and per joint; ``nmse`` (each joint's
        physical MSE divided by the variance of these test targets, averaged over joints: a
        constant predictor at the test mean scores 1); violation rates of the prediction and of
        the true q̈; counts.
    """
    err = ((out["pred"] - out["y"]) ** 2).double()  # (N, n) standardised units
    per_sample = err.mean(1)
    trajs = out["traj"].unique()
    per_traj = torch.stack([per_sample[out["traj"] == tr].mean() for tr in trajs])
    contact = out["phi"] > 0.5
    err_phys = ((out["qdd_pred"].double() - out["qdd_true"].double()) ** 2).mean(0)  # (n,)
    variance = out["qdd_true"].double().var(0, unbiased=False)  # (n,) of these test targets

    def masked(mask: Tensor) -> float:
        return float(per_sample[mask].mean()) if bool(mask.any()) else math.nan

    def violations(qdd: Tensor) -> tuple[float, float]:
        jdot = out["jdot_qd"] if second_order else None
        s = losses.contact_acceleration(qdd=qdd, u=out["u"], jc=out["jc"], jdot_qd=jdot)
        n_c, n_v, relu_sum = losses.violation_sums(s.double(), phi=out["phi"]).tolist()
        return (n_v / n_c, relu_sum / n_c) if n_c else (math.nan, math.nan)

    rate, mean = violations(out["qdd_pred"])
    rate_true, mean_true = violations(out["qdd_true"])
    nmse_per_joint = torch.where(variance > 0, err_phys / variance, torch.full_like(err_phys, math.nan))
    return {
        "nmse": float(nmse_per_joint.mean()),
        "nmse_per_joint": [float(v) for v in nmse_per_joint],
        "mse_phys": float(err_phys.mean()),
        "mse_phys_per_joint": [float(v) for v in err_phys],
        "mse": float(per_traj.mean()),
        "mse_pooled": float(per_sample.mean()),
        "mse_contact": masked(contact),
        "mse_free": masked(~contact),
        "mse_per_joint": [float(v) for v in err.mean(0)],
        "violation_rate": rate,
        "violation_mean": mean,
        "violation_rate_true": rate_true,
        "violation_mean_true": mean_true,
        "n_samples": int(per_sample.numel()),
        "n_trajectories": int(trajs.numel()),
        "n_contact": int(contact.sum()),
    }
