"""A group's metrics through an epoch: summed on the device as the steps run, read once at the epoch's end.

Also the names the group logs them under (``MemberGroup`` calls ``self.log`` with them): a group of one
logs ``train/loss``, ``val/mse``, ``test/mse``, ... as any LightningModule would; a group of K > 1 logs
``member<k>/val/mse``, ... one key per member (one value of ``val/mse`` would mean nothing for K runs).
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor


def logged_name(key: str, k: int, members: int) -> str:
    """The name member ``k``'s metric ``key`` is logged under in a group of ``members``."""
    return key if members == 1 else f"member{k}/{key}"


class EpochSums:
    """Tensors summed on the device under a key, taken (and cleared) by key prefix: no host sync until then."""

    def __init__(self) -> None:
        self._sums: dict[str, Tensor] = {}

    def add(self, key: str, value: Tensor) -> None:
        value = value.detach()
        self._sums[key] = self._sums[key] + value if key in self._sums else value.clone()

    def take(self, prefix: str) -> dict[str, Tensor]:
        """The sums under ``prefix`` (keys without it), removed from here."""
        out = {k[len(prefix) :]: v for k, v in self._sums.items() if k.startswith(prefix)}
        for k in out:
            del self._sums[prefix + k]
        return out


def train_metrics(
    sums: dict[str, Tensor],
    probes: dict[str, Tensor],
    *,
    rows: int,
    lambdas: Sequence[float],
    use_penalty: Sequence[bool],
) -> list[dict[str, float]]:
    """Each member's epoch means ``train/mse``, ``train/loss`` and, with the penalty, ``train/l_imp``,
    ``train/lambda`` and ``train/grad_cosine`` (mean over the epoch's gradient probes where L_IMP was active).

    Args:
        sums: ``mse``, ``l_imp``, ``loss`` (K,): each summed over the epoch's minibatches, weighted by their rows.
        probes: ``cosine``, ``count`` (K,) summed over the epoch's probes (empty: none ran).
        rows: Rows stepped this epoch (per member).
        lambdas: Each member's λ now.
        use_penalty: Which members have L_IMP.
    """
    k = len(use_penalty)
    means = {key: (value / max(rows, 1)).tolist() for key, value in sums.items()} if sums else {}
    cosines = (probes["cosine"] / probes["count"].clamp(min=1)).tolist() if probes else [None] * k
    counted = probes["count"].tolist() if probes else [0] * k
    metrics = []
    for i in range(k):
        m = {"train/mse": means["mse"][i], "train/loss": means["loss"][i]} if means else {}
        if use_penalty[i] and means:
            m.update({"train/l_imp": means["l_imp"][i], "train/lambda": lambdas[i]})
            if counted[i]:
                m["train/grad_cosine"] = cosines[i]
        metrics.append(m)
    return metrics
