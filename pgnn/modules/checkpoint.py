"""pgnn's one checkpoint format: what ``lightning.Trainer`` writes for a ``MemberGroup`` of one member.

A plain Trainer's ``ModelCheckpoint`` writes it; pgnn's ``Members`` callback writes each member of a
group in it (``member_checkpoint`` cuts member ``k`` out of the group's checkpoint: every state entry
but the normaliser has a leading member dimension, the hyper-parameters keep member ``k``'s settings);
``merge_member_checkpoints`` puts members back together to resume a group. ``MemberGroup.load_from_checkpoint``,
``Trainer.fit(ckpt_path=...)``, ``DynamicsModule.load`` (and so ``pgnn.export`` and ``pgnn.rollouts``) read
any of them. The Adam state is in the weights (``exp_avg_*``, ``adam_step``), not in ``optimizer_states``.
"""

from __future__ import annotations

import os
import pathlib

import torch

from pgnn.errors import CheckpointError
from pgnn.modules.member_group import MemberGroup


def read_checkpoint(path: str | os.PathLike) -> dict:
    """The checkpoint dictionary at ``path`` (on the CPU).

    Raises:
        CheckpointError: naming the file, when it does not exist, cannot be unpickled
            (truncated or corrupt) or is not a checkpoint of a ``MemberGroup``.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises RuntimeError, EOFError, UnpicklingError, ... for bad files
        raise CheckpointError(
            f"checkpoint {str(path)!r} cannot be read ({type(err).__name__}: {err}); the file is truncated or "
            "corrupt: delete it, or point to another checkpoint"
        ) from err
    hparams = checkpoint.get("hyper_parameters") if isinstance(checkpoint, dict) else None
    if not isinstance(hparams, dict) or "state_dict" not in checkpoint:
        raise CheckpointError(f"{str(path)!r} is not a pgnn checkpoint (it has no state_dict and hyper_parameters)")
    if "net_cfg" in hparams:
        raise CheckpointError(
            f"{str(path)!r} is a checkpoint of an earlier pgnn (one network per file, before the checkpoint became "
            "a MemberGroup's): this version reads only its own; retrain the run (delete its directory)"
        )
    if not {"net", "members"} <= hparams.keys():
        raise CheckpointError(f"{str(path)!r} is not a checkpoint of pgnn's MemberGroup (no net and members)")
    return checkpoint


def write_checkpoint(checkpoint: dict, path: str | os.PathLike) -> None:
    """``torch.save`` to ``path`` atomically (a temporary file renamed): a killed write leaves the old file."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.save(checkpoint, tmp)
    os.replace(tmp, path)


def _shared(key: str) -> bool:
    return key.startswith(MemberGroup.SHARED_STATE)


def member_checkpoint(group: dict, k: int, members_key: str) -> dict:
    """Member ``k``'s checkpoint cut from a checkpoint of its group (``Trainer`` dump of a ``MemberGroup``).

    A checkpoint of a group of one: member ``k``'s weights, Adam state, λ and normaliser, its settings
    in the hyper-parameters, its slice of the ``Members`` callback's state and the group's loop state.
    It resumes the member alone or in any group of members at the same epoch (``merge_member_checkpoints``).
    """
    state = {
        key: value.clone() if _shared(key) else value[k : k + 1].clone() for key, value in group["state_dict"].items()
    }
    hparams = {**group["hyper_parameters"], "members": [group["hyper_parameters"]["members"][k]]}
    callbacks = dict(group.get("callbacks", {}))
    if members_key in callbacks:
        callbacks[members_key] = {"members": [callbacks[members_key]["members"][k]]}
    return {**group, "state_dict": state, "hyper_parameters": hparams, "callbacks": callbacks}


def merge_member_checkpoints(checkpoints: list[dict], members_key: str) -> dict:
    """A checkpoint of the group of ``checkpoints``' members, in their order (each a group of one or more).

    A member without pgnn's ``Members`` state (a plain Trainer's checkpoint) starts its early
    stopping and best checkpoint afresh.

    Raises:
        CheckpointError: the checkpoints are not of one epoch (their group cannot continue in
            lockstep), hold weights only (no loop state), or differ in what members share.
    """
    epochs = {int(c["epoch"]) for c in checkpoints if "epoch" in c}
    if len(epochs) != 1 or any("loops" not in c for c in checkpoints):
        raise CheckpointError(
            f"member checkpoints of epochs {sorted(epochs)} cannot resume together (one epoch, and the loop state "
            "a Trainer writes with the weights, are needed)"
        )
    first = checkpoints[0]
    shared = {key: value for key, value in first["hyper_parameters"].items() if key != "members"}
    for c in checkpoints[1:]:
        if {key: value for key, value in c["hyper_parameters"].items() if key != "members"} != shared:
            raise CheckpointError(
                "member checkpoints differ in the network, optimiser or data: they cannot resume together"
            )
    state = {
        key: value.clone() if _shared(key) else torch.cat([c["state_dict"][key] for c in checkpoints])
        for key, value in first["state_dict"].items()
    }
    records, members = [], []
    for c in checkpoints:
        saved = c.get("callbacks", {}).get(members_key)
        members += c["hyper_parameters"]["members"]
        records += saved["members"] if saved else [{}] * len(c["hyper_parameters"]["members"])
    return {
        **first,
        "state_dict": state,
        "hyper_parameters": {**first["hyper_parameters"], "members": members},
        "callbacks": {**first.get("callbacks", {}), members_key: {"members": records}},
    }
