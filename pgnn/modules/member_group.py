"""The LightningModule that trains K runs at once as one stacked model (a single run is K = 1).

Members share the data, the network's architecture, batch size and Adam's settings; each has its own
``MemberSpec`` (``pgnn.modules.member_settings``): initial weights (made under its seed), minibatches
(shuffled by its seed), FFNN or PGNN, the penalty's kind and order, and its λ schedule, applied at the
start of every epoch. Every optimiser step is ``member_step``: all members' forward passes, losses,
gradients and Adam updates at once, compiled where possible; each counts as one step of
``trainer.global_step``. A member that is not ``active`` (stopped early, or failed: ``stop_members``,
which pgnn's ``pgnn.callbacks.members.Members`` calls) no longer changes.

A Lightning citizen: the constructor's arguments are plain values (``save_hyperparameters``), metrics go
through ``self.log`` (``train/loss``, ``val/mse``, ``test/mse``, ...; ``member<k>/...`` for K > 1), so a
plain ``lightning.Trainer`` with Lightning's callbacks and loggers trains, checkpoints, resumes and tests
it; a checkpoint of a group of one is pgnn's one checkpoint format (``pgnn.modules.checkpoint``).
Metrics are summed on the device through an epoch and read once at its end.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence
from typing import Any

import lightning.pytorch as L
import torch
from omegaconf import OmegaConf
from torch import Tensor, nn

from pgnn.modules import compaction
from pgnn.modules.epoch_metrics import EpochSums, logged_name, train_metrics
from pgnn.modules.gradient_probe import active_cosine, anneal, gradient_probe
from pgnn.modules.lambda_rules import ReLoBRaLo
from pgnn.modules.lightning_compat import count_optimizer_steps, steps_left
from pgnn.modules.member_evaluation import MemberEvaluation
from pgnn.modules.member_settings import AdamSettings, MemberSettings, MemberSpec
from pgnn.modules.member_step import TERMS, MemberStep, denormals_flushed
from pgnn.modules.minibatches import minibatches
from pgnn.modules.networks import member_net
from pgnn.modules.normaliser import Normaliser
from pgnn.modules.stacked import StackedMLP
from pgnn.modules.structure import EXTRA_PARAMETERS, STRUCTURES

# The member step is the optimiser (configure_optimizers returns None on purpose): Lightning's notice says nothing.
warnings.filterwarnings("ignore", message=r"`LightningModule.configure_optimizers` returned `None`")

STATEFUL_SETTINGS = ("lambda_imp", "mse_weight", "relobralo_weights", "relobralo_last", "relobralo_first")


def _plain(value: Any) -> Any:
    """A config node as plain containers (hyper-parameters are saved as plain values)."""
    return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value


def _stacked_net(net: dict, specs: Sequence[MemberSpec], structure: str | None) -> tuple[StackedMLP, Normaliser]:
    """The members' stacked network (each made under its seed; a structure's own per-member parameters
    after the layers) and the normaliser it needs (a structured model's has the prior's statistics)."""
    stacked = StackedMLP([member_net(net, s.seed) for s in specs])
    for name in EXTRA_PARAMETERS.get(structure, ()):
        stacked.register_parameter(name, nn.Parameter(torch.zeros(len(specs), 1, 1)))
    n_joints = stacked.out_dim if structure is None else (stacked.in_dim - 4) // 3  # inputs: 3n + 4
    return stacked, Normaliser(stacked.in_dim, n_joints, prior=structure is not None)


class MemberGroup(MemberEvaluation, L.LightningModule):
    """K forward-dynamics models trained together; member ``k`` trains as its run alone would.

    Args:
        net: The network's config (``conf/model/*.yaml`` ``net``: ``_target_`` and its arguments); each
            member's is made under the member's seed.
        members: Each member's settings (``MemberSpec`` or its fields as a dict).
        optimizer: Adam's ``lr``, ``betas``, ``eps`` (``AdamSettings`` or a dict).
        batch_size: Samples per optimiser step (paper: 16); a block is cut into slices of it.
        compile_step: Compile the member step (one warning and the uncompiled step where not possible).
        dataset_hashes: The training datasets' hashes, by environment (kept with the weights).
        structure: ``"residual"`` or ``"contact_force"``: the members are physics-structured models on
            the rigid-body prior (``pgnn.modules.structure``); None: plain networks.
        prior: The prior's ``{"error": ε, "seed": s}`` (``model.prior``; kept so the model is rebuilt
            with the prior it was trained on); None without a structure.
    """

    SHARED_STATE = ("normaliser.",)  # state_dict entries of the whole group; every other has a leading member dim

    def __init__(
        self,
        *,
        net: dict,
        members: Sequence[dict | MemberSpec],
        optimizer: dict | AdamSettings | None = None,
        batch_size: int = 16,
        compile_step: bool = True,
        dataset_hashes: dict | None = None,
        structure: str | None = None,
        prior: dict | None = None,
    ) -> None:
        super().__init__()
        if structure is not None and structure not in STRUCTURES:
            raise ValueError(f"structure = {structure!r} is not one of {STRUCTURES}")
        specs = [m if isinstance(m, MemberSpec) else MemberSpec(**_plain(m)) for m in members]
        if not specs:
            raise ValueError("a MemberGroup needs at least one member")
        adam = optimizer if isinstance(optimizer, AdamSettings) else AdamSettings(**(_plain(optimizer) or {}))
        net = _plain(net)
        self.save_hyperparameters(
            {
                "net": net,
                "members": [dataclasses.asdict(s) for s in specs],
                "optimizer": adam.as_dict(),
                "batch_size": int(batch_size),
                "compile_step": bool(compile_step),
                "dataset_hashes": _plain(dataset_hashes),
                "structure": structure,
                "prior": _plain(prior),
            }
        )
        self.structure = structure
        self.automatic_optimization = False
        self.k = len(specs)
        self.specs = specs
        self.schedules = [s.build_schedule() for s in specs]  # epoch -> λ; None: λ = 0 (FFNN)
        self.settings = MemberSettings(specs, self.schedules)
        self.settings.variants = dataclasses.replace(self.settings.variants, structure=structure)
        self.adam = adam
        self.batch_size = int(batch_size)
        self.net, self.normaliser = _stacked_net(net, specs, structure)
        self._names = [name for name, _ in self.net.named_parameters()]
        self._register_state()
        self.compile_step = bool(compile_step)
        self.step = MemberStep(compile=False)
        self._lambda_values: list[float | None] | None = None
        self._hyper: Tensor | None = None
        self._sums = EpochSums()
        self._compact: Tensor | None = None
        self._steps_done = 0
        self._bad_step: Tensor | None = None
        self._epoch_steps = 0
        self._train_rows = 0
        self._train_metrics: tuple[list[dict[str, float]], list[int | None]] | None = None
        self._test_batches: list[dict[str, Tensor]] = []
        self.val_metrics: list[dict[str, float]] = [{} for _ in specs]  # of the last validation
        self.test_outputs: list[dict[str, Tensor]] = []  # per member, at test end: predictions + batch fields
        self.test_metrics: list[dict] = []

    def _register_state(self) -> None:
        """The buffers beside the weights: Adam's moments and step counts, λ and ReLoBRaLo's state (kept in
        checkpoints, one entry per member), and who trains and projects now (the group's, not persistent)."""
        for name, p in self.net.named_parameters():
            self.register_buffer(f"exp_avg_{name}", torch.zeros_like(p))
            self.register_buffer(f"exp_avg_sq_{name}", torch.zeros_like(p))
        self.register_buffer("adam_step", torch.zeros(self.k))  # float32, as torch.optim.Adam's step
        # λ: set from the schedules each epoch, or the member's own (adaptive): kept in checkpoints
        self.register_buffer("lambda_imp", torch.zeros(self.k))
        self.register_buffer("relobralo_weights", torch.ones(self.k, 2))  # ReLoBRaLo's (w_MSE, w_IMP)
        self.register_buffer("mse_weight", torch.ones(self.k))  # w_MSE of a ReLoBRaLo member, else 1
        self.register_buffer("relobralo_last", torch.zeros(self.k, 2))  # L(t-1); 0: none yet
        self.register_buffer("relobralo_first", torch.zeros(self.k, 2))  # L(0); 0: none yet
        # Who trains and who projects, now: the group's state, not the checkpoints' (not persistent).
        self.register_buffer("active", torch.ones(self.k, dtype=torch.bool), persistent=False)
        self.register_buffer("projected", self.settings.projects.clone(), persistent=False)  # this epoch

    # ---- members ------------------------------------------------------------------------------

    def lambdas_at(self, epoch: int) -> list[float | None]:
        """Each member's λ of its schedule at ``epoch`` (0 without one); None for an adaptive member after
        its first epoch: its λ is its own (updated by the member step, kept in checkpoints).

        λ depends only on the epoch, so a resumed run continues the same schedule. To drive λ from
        outside, replace a member's entry of ``schedules`` (any callable ``epoch -> λ``).
        """
        own = [getattr(f, "adaptive", None) is not None and epoch > 0 for f in self.schedules]
        return [None if o else 0.0 if f is None else float(f(epoch)) for f, o in zip(self.schedules, own, strict=True)]

    def set_lambdas(self, values: Sequence[float | None]) -> None:
        """Each member's λ for the coming steps (None: its own, adaptive); copied to the device only when changed."""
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
        state = ("projected", "active", *STATEFUL_SETTINGS)
        return self.settings.step_settings({name: getattr(self, name) for name in state})

    @torch.no_grad()
    def load_member_weights(self, k: int, state: dict[str, Tensor]) -> None:
        """Set member ``k``'s network from the ``state_dict`` of a group of one (a member's checkpoint)."""
        for name in self._names:
            getattr(self.net, name)[k].copy_(state[f"net.{name}"][0])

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
        self.set_lambdas(self.lambdas_at(self.current_epoch))
        self._train_metrics = None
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
        left = steps_left(self._trainer)
        if left is not None and left * self.batch_size < block["x"].shape[1]:  # max_steps ends within this block
            block = {key: value[:, : left * self.batch_size] for key, value in block.items()}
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
        with denormals_flushed():
            stacked, sizes = self._step_block(block, (params, exp_avgs, exp_avg_sqs, steps), settings, rho, chosen)
        if chosen is not None:
            compaction.write_back([t for ts in full for t in ts], [*params, *exp_avgs, *exp_avg_sqs, steps], chosen)
            compaction.write_back(
                [full_settings[key] for key in STATEFUL_SETTINGS], [settings[key] for key in STATEFUL_SETTINGS], chosen
            )
            stacked = {key: compaction.spread(values, chosen, self.k, dim=1) for key, values in stacked.items()}
        weights = torch.tensor(sizes, dtype=block["x"].dtype, device=block["x"].device).unsqueeze(1)
        for key, values in stacked.items():
            self._sums.add(f"train/{key}", (values * weights).sum(0))
        self._train_rows += rows
        self._flag_non_finite(stacked["loss"], self.active)
        self._epoch_steps += len(sizes)
        count_optimizer_steps(self._trainer, len(sizes))

    def _step_block(self, block: dict[str, Tensor], state: tuple, settings: dict[str, Tensor], rho, chosen) -> tuple:
        """The member step on each ``batch_size`` slice of ``block``: each term ``(steps, members)``, the slices' sizes.

        ``state`` is the stepped members' parameters, Adam moments and step counts (updated in place).
        """
        params = state[0]
        hyper = self._hyper_tensor()
        y_mean, y_std = self.normaliser.y_mean, self.normaliser.y_std
        variants, stats = self.settings.variants, self.normaliser.structure_stats()
        collected: dict[str, list[Tensor]] = {key: [] for key in TERMS}
        sizes = []
        for i, batch in enumerate(minibatches(block, self.batch_size)):
            n = batch["x"].shape[1]
            step_settings = settings if rho is None else {**settings, "rho": rho[i]}
            self._steps_done += 1
            if variants.penalty and self._steps_done % self.settings.probe_every == 0:
                self._probe(params, batch, step_settings, chosen)
            terms = self.step(*state, hyper, batch, step_settings, y_mean, y_std, variants, stats, rows=n)
            for key in TERMS:
                collected[key].append(terms[key])
            sizes.append(n)
        return {key: torch.stack(values) for key, values in collected.items()}, sizes

    def _lookback_draws(self, block_idx: int, n_steps: int) -> Tensor:
        """(steps, K) ReLoBRaLo's lookback draws of this block (``ReLoBRaLo.lookback_draws``), on the device."""
        seeds = [spec.draw_seed for spec in self.specs]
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
        stats = gradient_probe(
            params, batch, settings, y_mean, y_std, self.settings.variants, self.normaliser.structure_stats()
        )
        cosine, count = active_cosine(stats, settings)
        if chosen is not None:
            cosine, count = (compaction.spread(v, chosen, self.k) for v in (cosine, count))
        self._sums.add("probe/cosine", cosine)
        self._sums.add("probe/count", count)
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

    def epoch_train_metrics(self) -> tuple[list[dict[str, float]], list[int | None]]:
        """This epoch's per-member training metrics (``epoch_metrics.train_metrics``) and the first
        non-finite step of each (None: none).

        Read from the device once an epoch (one host sync), at its end; later calls return the same.
        """
        if self._train_metrics is None:
            bad = self._bad_step.tolist() if self._bad_step is not None else [-1] * self.k
            self._bad_step = None
            metrics = train_metrics(
                self._sums.take("train/"),
                self._sums.take("probe/"),
                rows=self._train_rows,
                lambdas=self.lambdas(),
                use_penalty=[spec.use_penalty for spec in self.specs],
            )
            self._train_metrics = metrics, [b if b >= 0 else None for b in bad]
        return self._train_metrics

    def on_train_epoch_end(self) -> None:
        self._log_members(self.epoch_train_metrics()[0])

    @property
    def compile_seconds(self) -> float:
        """Seconds the training step has spent compiling so far (each graph's first call): the epoch line
        (``pgnn.callbacks.progress``) leaves them out of the time per epoch."""
        return self.step.compiling_seconds

    @property
    def steps_per_epoch(self) -> int:
        return self._epoch_steps

    def _log_members(self, metrics: Sequence[dict[str, Any]]) -> None:
        """``self.log`` each member's scalar metrics under ``logged_name`` (nothing without a trainer)."""
        if self._trainer is None:
            return
        for k, values in enumerate(metrics):
            for key, value in values.items():
                if isinstance(value, (int, float)) and not isinstance(value, bool):
                    self.log(logged_name(key, k, self.k), float(value), on_epoch=True)
