"""The LightningModule that trains K runs at once as one stacked model (a single run is K = 1).

Members share the training data, the network's architecture, batch size and Adam's settings, and
differ in what ``MemberSpec`` holds (``pgnn.modules.member_settings``): their initial weights (each
member's net is made under its own seed), their minibatches (``MemberBatches``, shuffled by each
member's seed), FFNN or PGNN, the penalty's kind and order, and λ (``LambdaSchedules`` sets it per
member each epoch). Every optimiser step is ``member_step``: all members' forward passes, losses,
gradients and Adam updates at once, compiled where possible. A member that is not ``active``
(stopped early, or failed) no longer changes. ``pgnn.callbacks.members.Members`` decides that, per
member, and stops it with ``stop_members``; it writes each member's checkpoints in
``DynamicsModule``'s format.

Metrics are kept per member: summed on the device through an epoch and read once at its end; the
test predictions are scored by ``pgnn.modules.scoring``.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import lightning.pytorch as L
import torch
from torch import Tensor

from pgnn.modules import compaction, losses
from pgnn.modules.gradient_probe import active_cosine, anneal, gradient_probe
from pgnn.modules.lambda_rules import ReLoBRaLo
from pgnn.modules.member_settings import AdamSettings, MemberSettings, MemberSpec
from pgnn.modules.member_step import TERMS, MemberStep, project
from pgnn.modules.networks import MLP
from pgnn.modules.normaliser import Normaliser
from pgnn.modules.scoring import score_test_outputs, validation_metrics
from pgnn.modules.stacked import StackedMLP

# The member step is the optimiser (configure_optimizers returns None on purpose): Lightning's notice says nothing.
warnings.filterwarnings("ignore", message=r"`LightningModule.configure_optimizers` returned `None`")

# Per-member state beyond the network and Adam, kept in each member's checkpoint (member_buffers)
MEMBER_BUFFERS = ("lambda_imp", "mse_weight", "relobralo_weights", "relobralo_last", "relobralo_first")
STATEFUL_SETTINGS = MEMBER_BUFFERS  # settings the member step updates in place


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
        self.settings = MemberSettings(specs)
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
        # Who trains and who projects, now: the group's state, not the checkpoints' (not persistent).
        self.register_buffer("active", torch.ones(self.k, dtype=torch.bool), persistent=False)
        self.register_buffer("projected", self.settings.projects.clone(), persistent=False)  # this epoch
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

    def stop_members(self, indices: Sequence[int]) -> None:
        """Members ``indices`` (stopped early, or failed) no longer change; the others are as they were."""
        stopped = torch.zeros(self.k, dtype=torch.bool)
        stopped[list(indices)] = True
        self.active.copy_(self.active & ~stopped.to(self.active.device))

    def member_settings(self) -> dict[str, Tensor]:
        """The member step's ``(K,)`` settings: the fixed ones (``MemberSettings``) and the group's state."""
        fixed = self.settings
        return {
            "lambda_imp": self.lambda_imp,
            "use_penalty": fixed.use_penalty,
            "squared_hinge": fixed.squared_hinge,
            "second_order": fixed.second_order,
            "projected": self.projected,
            "euclidean": fixed.euclidean,
            "active": self.active,
            "relobralo": fixed.relobralo,
            "adaptive_alpha": fixed.adaptive_alpha,
            "relobralo_temperature": fixed.relobralo_temperature,
            "lambda_start": fixed.lambda_start,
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
        chosen = compaction.compaction(self.active.tolist())
        self._compact = None if chosen is None else torch.tensor(chosen, device=self.active.device)
        self.projected.copy_(self.settings.projected_at(self.current_epoch))

    def training_step(self, block: dict[str, Tensor], block_idx: int) -> None:
        """Optimiser steps on consecutive ``batch_size`` slices of ``block`` (``(K, rows, ...)``, one block per member).

        A block holds several minibatches so that Lightning's per-step bookkeeping runs once per
        block; the sequence of minibatches and updates is the same as feeding them one by one.
        Only this epoch's ``compaction`` of the members is stepped (all of them until some stop).
        Every ``probe_every`` steps a gradient probe measures ∇L_MSE against ∇L_IMP (the cosine,
        and the annealing members' λ update) before the step.
        """
        full_settings = self.member_settings()
        settings = dict(full_settings)
        params = [getattr(self.net, name) for name in self._names]
        exp_avgs = [getattr(self, f"exp_avg_{name}") for name in self._names]
        exp_avg_sqs = [getattr(self, f"exp_avg_sq_{name}") for name in self._names]
        full = (params, exp_avgs, exp_avg_sqs, [self.adam_step])
        rows = block["x"].shape[1]
        n_steps = -(-rows // self.batch_size)
        rho = self._lookback_draws(block_idx, n_steps) if self.settings.variants.relobralo else None
        chosen = self._compact
        if chosen is not None:  # copies of the chosen members' slices, written back after the block
            block = dict(zip(block, compaction.select(list(block.values()), chosen), strict=True))
            settings = dict(zip(settings, compaction.select(list(settings.values()), chosen), strict=True))
            params, exp_avgs, exp_avg_sqs, [steps] = (compaction.select(ts, chosen) for ts in full)
            rho = rho.index_select(1, chosen) if rho is not None else None
        else:
            steps = self.adam_step
        stacked, sizes = self._step_block(block, (params, exp_avgs, exp_avg_sqs, steps), settings, rho, chosen)
        if chosen is not None:
            compaction.write_back([t for ts in full for t in ts], [*params, *exp_avgs, *exp_avg_sqs, steps], chosen)
            compaction.write_back(
                [full_settings[key] for key in STATEFUL_SETTINGS], [settings[key] for key in STATEFUL_SETTINGS], chosen
            )
            stacked = {key: compaction.spread(values, chosen, self.k, dim=1) for key, values in stacked.items()}
        weights = torch.tensor(sizes, dtype=block["x"].dtype, device=block["x"].device).unsqueeze(1)
        for key, values in stacked.items():
            self._add(f"train/{key}", (values * weights).sum(0))
        self._train_rows += rows
        self._flag_non_finite(stacked["loss"], self.active)
        self._epoch_steps += len(sizes)

    def _step_block(self, block: dict[str, Tensor], state: tuple, settings: dict[str, Tensor], rho, chosen) -> tuple:
        """The member step on each ``batch_size`` slice of ``block``: each term ``(steps, members)``, the slices' sizes.

        ``state`` is the stepped members' parameters, Adam moments and step counts (updated in place).
        """
        params = state[0]
        hyper = self._hyper_tensor()
        y_mean, y_std = self.normaliser.y_mean, self.normaliser.y_std
        variants = self.settings.variants
        collected: dict[str, list[Tensor]] = {key: [] for key in TERMS}
        sizes = []
        for i, start in enumerate(range(0, block["x"].shape[1], self.batch_size)):
            batch = {k: v[:, start : start + self.batch_size].contiguous() for k, v in block.items()}
            n = batch["x"].shape[1]
            step_settings = settings if rho is None else {**settings, "rho": rho[i]}
            self._steps_done += 1
            if variants.penalty and self._steps_done % self.settings.probe_every == 0:
                self._probe(params, batch, step_settings, chosen)
            terms = self.step(*state, hyper, batch, step_settings, y_mean, y_std, variants, rows=n)
            for key in TERMS:
                collected[key].append(terms[key])
            sizes.append(n)
        return {key: torch.stack(values) for key, values in collected.items()}, sizes

    def _lookback_draws(self, block_idx: int, n_steps: int) -> Tensor:
        """(steps, K) ReLoBRaLo's lookback draws of this block (``ReLoBRaLo.lookback_draws``), on the device."""
        seeds = [spec.seed for spec in self.specs]
        draws = ReLoBRaLo.lookback_draws(
            seeds, self.settings.expected_rho, epoch=self.current_epoch, block=block_idx, n_steps=n_steps
        )
        return draws.to(self.lambda_imp.device)

    def _probe(self, params: list[Tensor], batch: dict[str, Tensor], settings: dict[str, Tensor], chosen) -> None:
        """∇L_MSE and ∇L_IMP of every stepped member on this minibatch: their cosine (logged per epoch)
        and the annealing update of the annealing members' λ (``Annealing.update``), on the device.

        ``settings`` are the stepped members' (all, or this epoch's ``chosen``); their λ is updated.
        """
        y_mean, y_std = self.normaliser.y_mean, self.normaliser.y_std
        stats = gradient_probe(params, batch, settings, y_mean, y_std, self.settings.variants)
        cosine, count = active_cosine(stats, settings)
        if chosen is not None:
            cosine, count = (compaction.spread(v, chosen, self.k) for v in (cosine, count))
        self._add("probe/cosine", cosine)
        self._add("probe/count", count)
        due = [every > 0 and self._steps_done % every == 0 for every in self.settings.anneal_every]
        if any(due):
            due, annealing = torch.tensor(due, device=cosine.device), self.settings.annealing
            if chosen is not None:
                due, annealing = due.index_select(0, chosen), annealing.index_select(0, chosen)
            anneal(stats, settings, due=due & annealing)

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
        if bool(self.settings.second_order.any()):
            jdot = batch["jdot_qd"].expand(k, *batch["jdot_qd"].shape)
            s2 = losses.contact_acceleration(qdd=qdd, u=u, jc=jc, jdot_qd=jdot)
            s = torch.where(self.settings.second_order.unsqueeze(-1), s2, s)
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
        if sums:
            self.val_metrics = validation_metrics(sums)

    def on_test_epoch_start(self) -> None:
        self._test_batches = []

    def test_step(self, batch: dict[str, Tensor], batch_idx: int) -> None:
        self._test_batches.append({**batch, "pred": self._predict(batch, self.settings.projects).detach()})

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
            self.test_outputs.append(out)
            self.test_metrics.append(score_test_outputs(out, second_order=spec.second_order))
