"""Excitation: seeded, band-limited torque noise added to the controller's torque during generation.

Closed-loop data without excitation cannot identify how torque moves the arm: the applied
torque is the controller's function of the state and the reference, so a model can predict
q̈ from (q, q̇) and ignore τ (issue 24). ``dither`` adds a torque d(t) that is no function of
the state:

- d is white Gaussian noise at the simulation rate, low-passed by an ideal (brick-wall) filter
  in the frequency domain: every Fourier component above ``bandwidth_hz`` and the mean are
  removed (numpy's real FFT over the trajectory's whole simulated stream: settling phase,
  circle and any filter margin), so d holds no power above the bandwidth and averages to zero;
- each joint's d is then scaled to RMS ``level[j]`` (N m) over that stream, exactly;
- seeded per trajectory from ``env.seed`` and the circle's index (``trajectory_rng``), as the
  measurement noise is, in a stream of its own: same config, same dither; two trajectories,
  two independent dithers.

The applied torque is ``clip(controller's torque + d, -limits, limits)``: the controller's own
(clipped) command plus the dither, clipped again to the motor limits. That applied torque is
what MuJoCo integrates and what the dataset records (``tau_true``), so the labels are MuJoCo's
q̈ for the torque actually applied. ``excitation=none`` adds nothing (not even a zero): its data
are those of the code before excitation existed, bit for bit.
"""

from __future__ import annotations

import dataclasses

import numpy as np

NAMES = ("none", "dither")
DITHER_STREAM = 2  # seeds a trajectory's dither apart from its circle (0) and its measurement noise (1)


@dataclasses.dataclass(frozen=True)
class Excitation:
    """Settings from ``env.excitation`` (see the module docstring); a missing node is ``none``."""

    name: str
    level: np.ndarray | None = None  # (7,) N m, RMS per joint (dither only)
    bandwidth_hz: float | None = None  # dither only

    @classmethod
    def from_env(cls, env_cfg) -> Excitation:
        node = env_cfg.get("excitation")
        if node is None or str(node.get("name", "none")) == "none":
            return cls(name="none")
        return cls(
            name=str(node.name), level=np.asarray(node.level, dtype=float), bandwidth_hz=float(node.bandwidth_hz)
        )

    @property
    def active(self) -> bool:
        return self.name != "none"

    def torque(self, n_steps: int, timestep: float, rng: np.random.Generator) -> np.ndarray | None:
        """(n_steps, 7) dither torque at every simulation step, N m; None for ``none``."""
        if not self.active:
            return None
        unit = band_limited_noise(rng, n_steps, len(self.level), timestep=timestep, bandwidth_hz=self.bandwidth_hz)
        return unit * self.level


def trajectory_rng(seed: int, index: int) -> np.random.Generator:
    """The dither generator of trajectory ``index`` of an env seeded ``seed``."""
    return np.random.default_rng([int(seed), int(index), DITHER_STREAM])


def band_limited_noise(
    rng: np.random.Generator, n: int, dims: int, *, timestep: float, bandwidth_hz: float
) -> np.ndarray:
    """(n, dims) Gaussian noise sampled every ``timestep`` s, no power above ``bandwidth_hz`` nor at 0 Hz,
    each column scaled to RMS 1 exactly.

    Raises:
        ValueError: when no Fourier component lies in (0, bandwidth_hz] (a stream too short for the band).
    """
    spectrum = np.fft.rfft(rng.standard_normal((n, dims)), axis=0)
    frequencies = np.fft.rfftfreq(n, d=timestep)
    keep = (frequencies > 0) & (frequencies <= bandwidth_hz)
    if not keep.any():
        raise ValueError(
            f"no frequency of a {n * timestep:g} s stream lies in (0, {bandwidth_hz:g}] Hz: "
            f"the bandwidth must be at least 1 / {n * timestep:g} s"
        )
    spectrum[~keep] = 0.0
    noise = np.fft.irfft(spectrum, n=n, axis=0)
    return noise / np.sqrt(np.mean(noise**2, axis=0))


def apply(tau: np.ndarray, dither: np.ndarray, torque_limits: np.ndarray) -> tuple[np.ndarray, bool]:
    """The applied torque ``clip(tau + dither)`` and whether the sum was clipped."""
    wanted = tau + dither
    applied = np.clip(wanted, -torque_limits, torque_limits)
    return applied, bool(np.any(applied != wanted))


def apply_into(tau: np.ndarray, dither: np.ndarray, lower: np.ndarray, upper: np.ndarray, scratch) -> bool:
    """``apply`` in place, bit for bit: ``tau`` becomes ``clip(tau + dither, lower, upper)``; whether it clipped.

    ``scratch`` is a pair of (nv,) buffers, float64 and bool, reused from one step to the next
    (the generation loop runs this at every simulation step).
    """
    wanted, mask = scratch
    np.add(tau, dither, out=wanted)
    np.maximum(wanted, lower, out=tau)
    np.minimum(tau, upper, out=tau)
    return bool(np.count_nonzero(np.not_equal(tau, wanted, out=mask)))


class DitherAdder:
    """Adds a dither to a torque in place, clipped to the motor limits (``apply_into``): what the generation
    does at every step, and the re-simulation that checks excited data (``pgnn.sim.reference``) again."""

    def __init__(self, torque_limits: np.ndarray, *, rows: int | None = None) -> None:
        self.lower, self.upper = -torque_limits, np.array(torque_limits, dtype=float)
        shape = (len(torque_limits),) if rows is None else (rows, len(torque_limits))
        self.scratch = (np.empty(shape), np.empty(shape, dtype=bool))

    def add(self, tau: np.ndarray, dither: np.ndarray) -> bool:
        """``tau`` (nv,) becomes clip(tau + dither) (``dither`` (nv,) N m); whether it clipped."""
        return apply_into(tau, dither, self.lower, self.upper, self.scratch)

    def add_rows(self, tau: np.ndarray, dither: np.ndarray) -> np.ndarray:
        """``add`` of R torques at once (``rows=R``; (R, nv) each), every row as alone; (R,) whether each clipped."""
        apply_into(tau, dither, self.lower, self.upper, self.scratch)
        return self.scratch[1].any(axis=1)
