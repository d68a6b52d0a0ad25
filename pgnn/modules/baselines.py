"""Trivial baselines, scored exactly as the networks are: closed-form fits and physics, no training loop.

- ``constant``: the training mean of q̈ (physical: the stored targets' mean, de-standardised).
- ``linear``: ordinary least squares of the standardised targets on the 25 standardised inputs
  (q, q̇, τ, u, φ, as the networks see them) plus a bias, in float64. Standardising is affine, so
  this is the same predictor as a physical fit; it is only better conditioned. The design is
  rank-deficient by construction (u is ``φ · n`` for a plane normal n, so on a flat plane u_x
  and u_y are zero and u_z equals φ; on the flat plane with horizontal circles φ is constant
  too): ``numpy.linalg.lstsq``'s minimum-norm solution handles that without a ridge. Its
  cut-off ``LINEAR_RCOND`` treats singular values below 1e-6 of the largest as zero: columns
  that are collinear in physical units differ by float32 rounding after standardising
  (about 3e-8 relative), while the smallest genuine singular value of the real designs is
  about 4e-5 relative.
- ``rigid_body``: no learning: MuJoCo's contact-free forward dynamics of the same robot
  (``pgnn.sim.rigid_body_qdd``) at the q, q̇, τ the model is given, i.e. the *measured* inputs in
  the noisy regime (the label there is measured too). Each test row uses the scene of its own
  environment. It matches the label wherever no contact force acts and misses exactly the
  contact force's effect elsewhere.

Every baseline's test output has the networks' layout (``MemberGroup.on_test_epoch_end``) and is
scored by the same ``pgnn.modules.scoring.score_test_outputs``, over the whole test set and per environment.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from pgnn.errors import ConfigError
from pgnn.modules.scoring import score_test_outputs
from pgnn.sim.harness import Predict
from pgnn.sim.prior import rigid_body_prior

BASELINES = ("constant", "linear", "rigid_body")
LINEAR_RCOND = 1e-6  # relative singular-value cut-off of the least-squares fit (see the module docstring)
_PHYSICAL_INPUTS = ("q", "qd", "tau")  # the first 21 input columns, in this order
_TRAJ_STRIDE = 1_000_000  # the data module's global trajectory id: env index * 10^6 + trajectory


def fit_constant(y: Tensor) -> Tensor:
    """The mean target.

    Args:
        y: (N, n) training targets.

    Returns:
        (n,) their mean, float64.
    """
    return y.to(torch.float64).mean(0)


def fit_linear(x: Tensor, y: Tensor, *, rcond: float = LINEAR_RCOND) -> tuple[Tensor, Tensor]:
    """Least squares ``y ≈ x W + b``, minimum-norm where the design ``[x, 1]`` is rank-deficient.

    Args:
        x: (N, d) inputs.
        y: (N, n) targets.
        rcond: Singular values of ``[x, 1]`` below ``rcond`` times the largest count as zero.

    Returns:
        ``W`` (d, n) and ``b`` (n,), float64.
    """
    if x.ndim != 2 or y.ndim != 2 or x.shape[0] != y.shape[0]:
        raise ValueError(f"x must be (N, d) and y (N, n) with the same N; got {tuple(x.shape)}, {tuple(y.shape)}")
    design = np.concatenate([x.double().cpu().numpy(), np.ones((x.shape[0], 1))], axis=1)
    solution, *_ = np.linalg.lstsq(design, y.double().cpu().numpy(), rcond=rcond)
    solution = torch.from_numpy(solution)
    return solution[:-1], solution[-1]


def predict_linear(x: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
    """``x W + b``: (N, d) inputs, (d, n) weights, (n,) bias -> (N, n), float64."""
    return x.to(torch.float64) @ weight + bias


def physical_inputs(datamodule, *, part: str = "test") -> dict[str, np.ndarray]:
    """Physical q, q̇, τ of the rows of a validation or test part, in float64 and in the part's order.

    Read from the datasets' raw arrays (the part's x is float32 and standardised) and checked
    against the de-standardised x.

    Args:
        datamodule: A set-up ``ContactDataModule``.
        part: ``"val"`` or ``"test"`` (the parts that carry each row's environment and trajectory).

    Returns:
        ``q`` (N, 7) rad, ``qd`` (N, 7) rad/s, ``tau`` (N, 7) N m.
    """
    rows = datamodule.parts[part]
    env = rows["env"].cpu().numpy()
    traj = rows["traj"].cpu().numpy() % _TRAJ_STRIDE
    n = len(env)
    out = {f: np.empty((n, 7)) for f in _PHYSICAL_INPUTS}
    for e in np.unique(env):
        at = env == e
        arrays = datamodule.datasets[datamodule.env_names[e]].arrays
        mask = np.isin(arrays["traj"], np.unique(traj[at]))  # the data module keeps each env's stored order
        if int(mask.sum()) != int(at.sum()):
            raise RuntimeError(f"env {datamodule.env_names[e]}: {int(at.sum())} {part} rows, {int(mask.sum())} raw")
        for f in _PHYSICAL_INPUTS:
            out[f][at] = arrays[f][mask]
    norm = datamodule.normaliser
    width = 7 * len(_PHYSICAL_INPUTS)
    x_std, x_mean = norm.x_std[:width].double().cpu(), norm.x_mean[:width].double().cpu()
    seen = (rows["x"][:, :width].double().cpu() * x_std + x_mean).numpy()
    raw = np.concatenate([out[f] for f in _PHYSICAL_INPUTS], axis=1)
    error = np.abs(seen - raw)
    if np.any(error > 1e-5 * (np.abs(raw) + x_std.numpy())):  # float32 rounding is ~1e-7 of these
        raise RuntimeError(f"the raw {part} inputs do not match the data module's x (max |Δ| {error.max():.3g})")
    return out


def predict_baseline(name: str, datamodule, *, part: str = "test", prior: dict | None = None) -> Tensor:
    """One baseline's q̈ for the rows of ``datamodule.parts[part]``, fitted on the training part.

    Args:
        name: One of ``BASELINES``.
        datamodule: A ``ContactDataModule`` (set up here if it is not yet).
        part: ``"train"``, ``"val"`` or ``"test"`` (``rigid_body``: ``"val"`` or ``"test"``).
        prior: ``rigid_body``'s ``{"error": ε, "seed": s}`` (``model.prior``); None: exact.

    Returns:
        (N, 7) q̈ in rad/s², float64.

    Raises:
        ConfigError: ``name`` is not a baseline.
    """
    if name not in BASELINES:
        raise ConfigError(f"model.baseline = {name!r} is not a baseline; allowed: {', '.join(BASELINES)}")
    if name == "rigid_body" and part not in ("val", "test"):
        raise ValueError(f"part = {part!r}: rigid_body predicts the 'val' or 'test' part only")
    datamodule.setup("fit")
    norm = datamodule.normaliser
    y_mean, y_std = norm.y_mean.double().cpu(), norm.y_std.double().cpu()
    train, rows = datamodule.parts["train"], datamodule.parts[part]
    if name == "constant":
        mean = fit_constant(train["y"].cpu()) * y_std + y_mean
        return mean.expand(rows["y"].shape[0], -1).clone()
    if name == "linear":
        weight, bias = fit_linear(train["x"].cpu(), train["y"].cpu())
        return predict_linear(rows["x"].cpu(), weight, bias) * y_std + y_mean
    inputs = physical_inputs(datamodule, part=part)
    env = rows["env"].cpu().numpy()
    qdd = np.empty((len(env), 7))
    for e in np.unique(env):
        at = env == e
        scene = datamodule.scene(datamodule.env_names[e])
        qdd[at] = rigid_body_prior(scene, **(prior or {})).qdd(*(inputs[f][at] for f in _PHYSICAL_INPUTS))
    return torch.from_numpy(qdd)


def baseline_test_outputs(name: str, datamodule, *, prior: dict | None = None) -> dict[str, Tensor]:
    """The test outputs of a baseline, laid out as a network's (``MemberGroup.test_outputs``).

    Returns:
        The test part's fields (``x``, ``y``, ``phi``, ``u``, ``jc``, ``jdot_qd``, ``traj``, ``t``,
        ``env``) plus ``pred`` (N, 7) standardised, ``qdd_pred`` (N, 7) and ``qdd_true`` (N, 7) in
        rad/s², float32 as the networks' (``qdd_true`` de-standardised from ``y``, as theirs).
    """
    qdd_pred = predict_baseline(name, datamodule, part="test", prior=prior)
    norm = datamodule.normaliser
    shared = {k: v.cpu() for k, v in datamodule.parts["test"].items()}
    pred = ((qdd_pred - norm.y_mean.double().cpu()) / norm.y_std.double().cpu()).to(torch.float32)
    return {
        **shared,
        "pred": pred,
        "qdd_pred": qdd_pred.to(torch.float32),
        "qdd_true": shared["y"] * norm.y_std.cpu() + norm.y_mean.cpu(),  # = denormalise_y, on the CPU
    }


def fit_and_test_baseline(name: str, datamodule, *, second_order: bool = False, prior: dict | None = None) -> dict:
    """Fit a baseline on the training part and score it on the test part, as a network is scored.

    Args:
        name: One of ``BASELINES``.
        datamodule: A ``ContactDataModule``; each test row's environment config is ``datamodule.envs``.
        second_order: Whether violations include ``uᵀ J̇_c q̇`` (``model.loss.second_order``).

    Returns:
        The metrics of ``score_predictions`` with ``per_env`` (environment index -> the same metrics),
        the structure of ``MemberGroup.test_metrics[k]``.
    """
    return score_test_outputs(baseline_test_outputs(name, datamodule, prior=prior), second_order=second_order)


def baseline_predictor(name: str, datamodule, *, env: str, prior: dict | None = None) -> Predict:
    """A baseline as a ``pgnn.sim.harness.Predict``, fitted on the training part as ``predict_baseline`` fits it.

    What ``fit_and_test_baseline`` scores at the recorded test inputs, made callable at any state:
    ``constant`` returns the training mean of q̈; ``linear`` standardises the 25 inputs with the
    training statistics and applies the least-squares fit; ``rigid_body`` is ``rigid_body_qdd`` in
    ``env``'s scene (``u`` and ``phi`` unused).

    Args:
        name: One of ``BASELINES``.
        datamodule: A ``ContactDataModule`` (set up here if it is not yet).
        env: The environment the model is rolled out in (``datamodule.envs`` key).

    Returns:
        ``predict(q, qd, tau, u, phi) -> qdd``: numpy float64, (B, 7), (B, 7), (B, 7), (B, 3), (B,) -> (B, 7) rad/s².

    Raises:
        ConfigError: ``name`` is not a baseline, or ``env`` is not one of the data module's.
    """
    if name not in BASELINES:
        raise ConfigError(f"model.baseline = {name!r} is not a baseline; allowed: {', '.join(BASELINES)}")
    if env not in datamodule.envs:
        raise ConfigError(f"env {env!r} is not one of the data module's: {sorted(datamodule.envs)}")
    if name == "rigid_body":
        rigid_body = rigid_body_prior(datamodule.scene(env), **(prior or {}))
        return lambda q, qd, tau, u, phi: rigid_body.qdd(q, qd, tau)
    datamodule.setup("fit")
    norm = datamodule.normaliser
    y_mean, y_std = norm.y_mean.double().cpu(), norm.y_std.double().cpu()
    train = datamodule.parts["train"]
    if name == "constant":
        mean = (fit_constant(train["y"].cpu()) * y_std + y_mean).numpy()
        return lambda q, qd, tau, u, phi: np.tile(mean, (len(q), 1))
    weight, bias = fit_linear(train["x"].cpu(), train["y"].cpu())
    x_mean, x_std = norm.x_mean.double().cpu(), norm.x_std.double().cpu()

    def linear(q: np.ndarray, qd: np.ndarray, tau: np.ndarray, u: np.ndarray, phi: np.ndarray) -> np.ndarray:
        # the data module's input order (INPUT_FIELDS): q, qd, tau, u, phi
        x = torch.from_numpy(np.concatenate([q, qd, tau, u, np.asarray(phi)[:, None]], axis=1).astype(np.float64))
        return (predict_linear((x - x_mean) / x_std, weight, bias) * y_std + y_mean).numpy()

    return linear
