"""Reading a checkpoint file with one clear error when it is missing, truncated or foreign."""

from __future__ import annotations

import os
import pathlib

import torch

from pgnn.errors import CheckpointError


def read_checkpoint(path: str | os.PathLike) -> dict:
    """The checkpoint dictionary at ``path`` (on the CPU).

    Raises:
        CheckpointError: naming the file, when it does not exist, cannot be unpickled
            (truncated or corrupt) or lacks the weights and hyper-parameters pgnn saves.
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
    if not isinstance(checkpoint, dict) or not {"state_dict", "hyper_parameters"} <= checkpoint.keys():
        raise CheckpointError(f"{str(path)!r} is not a pgnn checkpoint (it has no state_dict and hyper_parameters)")
    return checkpoint


def write_checkpoint(checkpoint: dict, path: str | os.PathLike) -> None:
    """``torch.save`` to ``path`` atomically (a temporary file renamed): a killed write leaves the old file."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.save(checkpoint, tmp)
    os.replace(tmp, path)


def member_checkpoint(group: dict, module, k: int, members_key: str) -> dict:
    """Member ``k``'s checkpoint from a checkpoint of its group (``Trainer`` dump of a ``MemberGroup``).

    The member's weights and normaliser as ``DynamicsModule.state_dict()``, its Adam state as
    ``torch.optim.Adam.state_dict()``, its hyper-parameters, its slice of the ``Members`` callback's
    state and the group's loop state: ``DynamicsModule.load`` reads it, and it resumes the member
    alone or in any group of members at the same epoch (``merge_member_checkpoints``).
    """
    state, adam = module.member_state(k)
    callbacks = dict(group.get("callbacks", {}))
    if members_key in callbacks:
        callbacks[members_key] = {"members": [callbacks[members_key]["members"][k]]}
    return {
        "epoch": group["epoch"],
        "global_step": int(module.adam_step[k]),
        "pytorch-lightning_version": group.get("pytorch-lightning_version"),
        "state_dict": state,
        "hyper_parameters": dict(module.specs[k].hparams),
        "optimizer_states": [adam],
        "lr_schedulers": [],
        "loops": group.get("loops"),
        "callbacks": callbacks,
        # the member's state beyond its network and Adam (λ of an adaptive schedule, ReLoBRaLo's weights)
        "member_buffers": {name: getattr(module, name)[k].detach().cpu().clone() for name in module.MEMBER_BUFFERS},
    }


def merge_member_checkpoints(checkpoints: list[dict], module, members_key: str) -> dict:
    """A checkpoint of ``module`` (a ``MemberGroup``) put together from its members' checkpoints.

    Raises:
        CheckpointError: the checkpoints are not of one epoch (their group cannot continue in
            lockstep), or one lacks what a member checkpoint holds.
    """
    epochs = {int(c["epoch"]) for c in checkpoints}
    if len(epochs) != 1:
        raise CheckpointError(
            f"member checkpoints are of different epochs {sorted(epochs)}: they cannot resume together"
        )
    for c in checkpoints:
        if "loops" not in c or members_key not in c.get("callbacks", {}) or len(c.get("optimizer_states", [])) != 1:
            raise CheckpointError("a checkpoint to resume from was not written by this version of pgnn's training")
    with torch.no_grad():
        state = {k: v.clone() for k, v in module.state_dict().items()}
        for k, c in enumerate(checkpoints):
            weights = {key[4:]: v for key, v in c["state_dict"].items() if key.startswith("net.")}
            adam = c["optimizer_states"][0]["state"]
            for index, (stacked, mlp_name) in enumerate(module.net.member_parameter_names()):
                state[f"net.{stacked}"][k] = module.net.stacked_layout(stacked, weights[mlp_name])
                state[f"exp_avg_{stacked}"][k] = module.net.stacked_layout(stacked, adam[index]["exp_avg"])
                state[f"exp_avg_sq_{stacked}"][k] = module.net.stacked_layout(stacked, adam[index]["exp_avg_sq"])
            state["adam_step"][k] = float(adam[0]["step"])
            for name, value in c.get("member_buffers", {}).items():
                state[name][k] = value
        for key in module.normaliser.state_dict():
            state[f"normaliser.{key}"] = checkpoints[0]["state_dict"][f"normaliser.{key}"].clone()
    callbacks = dict(checkpoints[0]["callbacks"])
    callbacks[members_key] = {"members": [c["callbacks"][members_key]["members"][0] for c in checkpoints]}
    return {
        "epoch": checkpoints[0]["epoch"],
        "global_step": checkpoints[0]["global_step"],
        "pytorch-lightning_version": checkpoints[0].get("pytorch-lightning_version"),
        "state_dict": state,
        "optimizer_states": [],
        "lr_schedulers": [],
        "loops": checkpoints[0]["loops"],
        "callbacks": callbacks,
    }
