"""How predictions are scored: test metrics (the same for networks and baselines; all of a test set and per
environment) and the members' validation metrics."""

from __future__ import annotations

import math

import torch
from torch import Tensor

from pgnn.modules import losses


def score_test_outputs(out: dict[str, Tensor], *, second_order: bool = False) -> dict:
    """``score_predictions`` over the whole test set, plus ``per_env`` keyed by environment index.

    Args:
        out: What ``score_predictions`` takes, plus ``env`` (N,): each sample's environment index.
        second_order: Whether violations include ``uᵀ J̇_c q̇`` (as the model's constraint does).
    """
    metrics = score_predictions(out, second_order=second_order)
    metrics["per_env"] = {
        int(env): score_predictions({k: v[out["env"] == env] for k, v in out.items()}, second_order=second_order)
        for env in out["env"].unique().tolist()
    }
    return metrics


def score_predictions(out: dict[str, Tensor], *, second_order: bool) -> dict:
    """Test metrics of one model on a test set (all of it, or one environment's part).

    Args:
        out: ``pred``/``y`` (N, n) standardised, ``qdd_pred``/``qdd_true`` (N, n) rad/s², ``phi``, ``u``,
            ``jc``, ``jdot_qd``, ``traj`` of each sample; optionally ``j_tip`` (N, 3, n), the tip's
            translational Jacobian of every sample (``jc`` in contact; needed for ``tip_acc_rms`` where
            any sample is free, since ``jc`` is zero there).
        second_order: Whether violations include ``uᵀ J̇_c q̇`` (as the model's constraint does).

    Returns:
        ``mse`` (the paper's metric: standardised with the training statistics, mean over test
        trajectories of each trajectory's mean), its pooled, contact and free parts and per joint;
        ``mse_phys`` (rad²/s⁴, mean over joints, pooled) and per joint; ``nmse`` (each joint's
        physical MSE divided by the variance of these test targets, averaged over joints: a
        constant predictor at the test mean scores 1; one joint of near-zero variance dominates it),
        ``nmse_pooled`` (``pooled_nmse``), ``tip_acc_rms`` and ``tip_acc_normal_rms`` (``tip_acceleration_errors``);
        violation rates of the prediction and of the true q̈; counts.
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

    rate, mean = _violations(out, out["qdd_pred"], second_order=second_order)
    rate_true, mean_true = _violations(out, out["qdd_true"], second_order=second_order)
    nmse_per_joint = torch.where(variance > 0, err_phys / variance, torch.full_like(err_phys, math.nan))
    tip_rms, normal_rms = tip_acceleration_errors(out)
    return {
        "nmse": float(nmse_per_joint.mean()),
        "nmse_pooled": pooled_nmse(out["qdd_pred"], out["qdd_true"]),
        "tip_acc_rms": tip_rms,
        "tip_acc_normal_rms": normal_rms,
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


def _violations(out: dict[str, Tensor], qdd: Tensor, *, second_order: bool) -> tuple[float, float]:
    """Violation rate and mean violation of ``qdd`` over the in-contact samples of ``out`` (NaN without any)."""
    jdot = out["jdot_qd"] if second_order else None
    s = losses.contact_acceleration(qdd=qdd, u=out["u"], jc=out["jc"], jdot_qd=jdot)
    n_c, n_v, relu_sum = losses.violation_sums(s.double(), phi=out["phi"]).tolist()
    return (n_v / n_c, relu_sum / n_c) if n_c else (math.nan, math.nan)


def pooled_nmse(qdd_pred: Tensor, qdd_true: Tensor) -> float:
    """Σ_j MSE_j / Σ_j Var_j of (N, n) physical predictions against targets (the variance of these targets).

    Pooled over joints, so a joint of near-zero variance (joint 7 on the flat plane) weighs by its
    variance, not by 1/n as in the per-joint mean ``nmse``; a constant predictor at the mean scores 1.
    """
    err = ((qdd_pred.double() - qdd_true.double()) ** 2).mean(0).sum()
    variance = qdd_true.double().var(0, unbiased=False).sum()
    return float(err / variance) if float(variance) > 0 else math.nan


def tip_acceleration_errors(out: dict[str, Tensor]) -> tuple[float, float]:
    """RMS of the tip's Cartesian acceleration error |J (q̈̂ − q̈)| and, in contact, of its normal part uᵀJ_c(q̈̂ − q̈).

    J̇ q̇ is the same for both accelerations at a state, so it cancels. m/s².

    Args:
        out: ``qdd_pred``, ``qdd_true`` (N, n) rad/s²; ``phi`` (N,); ``u`` (N, 3); ``jc`` (N, 3, n) the
            contact Jacobian (zero where phi = 0); optionally ``j_tip`` (N, 3, n) for every sample.

    Returns:
        (``tip_acc_rms`` over all samples, NaN where a sample is free and ``j_tip`` is not given;
        ``tip_acc_normal_rms`` over the samples in contact, NaN without any).
    """
    diff = out["qdd_pred"].double() - out["qdd_true"].double()
    contact = out["phi"] > 0.5
    jacobian = out.get("j_tip")
    if jacobian is None and not bool(contact.all()):
        tip_rms = math.nan
    else:
        a = torch.einsum("nij,nj->ni", (out["jc"] if jacobian is None else jacobian).double(), diff)
        tip_rms = float(a.pow(2).sum(1).mean().sqrt()) if a.shape[0] else math.nan
    if not bool(contact.any()):
        return tip_rms, math.nan
    a_c = torch.einsum("nij,nj->ni", out["jc"][contact].double(), diff[contact])
    normal = (out["u"][contact].double() * a_c).sum(1)
    return tip_rms, float(normal.pow(2).mean().sqrt())


def validation_metrics(sums: dict[str, Tensor]) -> list[dict[str, float]]:
    """Each member's ``val/mse``, ``val/l_imp`` and ``val/violation_rate`` from its sums over the validation set.

    Args:
        sums: ``sq`` (K,) summed squared standardised errors, ``count`` () the entries summed per
            member, ``viol`` (K, 3) ``losses.violation_sums`` (contact samples, violating ones, summed violation).
    """
    n_contact, n_violating, relu_sum = sums["viol"].unbind(-1)
    denom = n_contact.clamp(min=1)
    mse = (sums["sq"] / sums["count"]).tolist()
    l_imp = (relu_sum / denom).tolist()
    rate = (n_violating / denom).tolist()
    return [{"val/mse": m, "val/l_imp": i, "val/violation_rate": r} for m, i, r in zip(mse, l_imp, rate, strict=True)]
