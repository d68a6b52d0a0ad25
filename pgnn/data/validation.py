"""Checks of every generation setting, run before any simulation starts.

Each rule names a key of the ``env`` config, a predicate and what is allowed, so a bad
value produces one message: ``env.<key>=<value>: <allowed>``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from pgnn.errors import ConfigError
from pgnn.sim import FRICTION_CONES, INTEGRATORS, OBSERVATION_KINDS, Observation
from pgnn.sim.excitation import NAMES as EXCITATIONS


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _integer(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _positive(v: Any) -> bool:
    return _number(v) and v > 0


def _non_negative(v: Any) -> bool:
    return _number(v) and v >= 0


def _vector(n: int, element: Callable[[Any], bool] = _number) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, list | tuple | ListConfig) and len(v) == n and all(element(x) for x in v)


def _at_least(k: int) -> Callable[[Any], bool]:
    return lambda v: _integer(v) and v >= k


def _within(low: float, high: float) -> Callable[[Any], bool]:
    """A number in [low, high)."""
    return lambda v: _number(v) and low <= v < high


@dataclasses.dataclass(frozen=True)
class Rule:
    key: str  # dotted path inside the env config
    check: Callable[[Any], bool]
    allowed: str


RULES: tuple[Rule, ...] = (
    Rule("name", lambda v: isinstance(v, str) and v.isidentifier(), "a non-empty name of letters, digits and _"),
    Rule("regime", lambda v: isinstance(v, str) and v.isidentifier(), "a regime name (set by conf/regime/<name>.yaml)"),
    Rule("n_trajectories", _at_least(1), "an integer >= 1"),
    Rule("period_s", _positive, "a number > 0 (seconds per circle)"),
    Rule("seed", lambda v: _integer(v) and v >= 0, "an integer >= 0"),
    Rule("robot.torque_limits", _vector(7, _positive), "7 numbers > 0 (N m)"),
    Rule("cone.height", _positive, "a number > 0 (m)"),
    Rule("cone.base_radius", _positive, "a number > 0 (m)"),
    Rule("cone.segments", _at_least(3), "an integer >= 3"),
    Rule("cone.mass", _positive, "a number > 0 (kg)"),
    Rule("cone.tip_radius", _positive, "a number > 0 (m), smaller than cone.height"),
    Rule("plane.size", _vector(3, _positive), "3 numbers > 0 (full extents, m)"),
    Rule("plane.pos", _vector(3), "3 numbers (box centre, m)"),
    Rule("plane.incline_deg", lambda v: _number(v) and 0 <= v < 90, "a number in [0, 90) (degrees)"),
    Rule("plane.condim", lambda v: v in (1, 3, 4, 6) and _integer(v), "1, 3, 4 or 6"),
    Rule("plane.friction", _vector(3, _non_negative), "3 numbers >= 0 (sliding, torsional, rolling)"),
    Rule("plane.solref", _vector(2), "2 numbers (timeconst, dampratio; or -stiffness, -damping)"),
    Rule("plane.solimp", _vector(5), "5 numbers (dmin, dmax, width, midpoint, power)"),
    Rule("sim.timestep", _positive, "a number > 0 (s)"),
    Rule("sim.record_hz", _positive, "a number > 0 (Hz)"),
    Rule("sim.settle_s", _non_negative, "a number >= 0 (s simulated before each circle)"),
    Rule("sim.integrator", lambda v: v in INTEGRATORS, f"one of {sorted(INTEGRATORS)}"),
    Rule("sim.friction_cone", lambda v: v in FRICTION_CONES, f"one of {sorted(FRICTION_CONES)}"),
    Rule("sim.impratio", _positive, "a number > 0"),
    Rule("sim.solver_iterations", _at_least(1), "an integer >= 1"),
    Rule("sim.solver_tolerance", _non_negative, "a number >= 0"),
    Rule("sim.warmstart", lambda v: isinstance(v, bool), "true or false"),
    Rule("phi.tolerance", _within(0.0, 0.01), "a number in [0, 0.01) (m; 0 = geometric contact)"),
    Rule("observation.kind", lambda v: v in OBSERVATION_KINDS, f"one of {list(OBSERVATION_KINDS)}"),
    # upper bounds: beyond them a value is a pose error or a broken sensor, not sensor noise
    Rule("observation.q_noise_std", _within(0.0, 0.01), "a number in [0, 0.01) (rad, encoder noise std)"),
    Rule("observation.tau_noise_std", _within(0.0, 5.0), "a number in [0, 5) (N m, torque sensor noise std)"),
    Rule("observation.lowpass_hz", _positive, "a number > 0 (Hz)"),
    Rule("controller.kp", _non_negative, "a number >= 0 (1/s^2)"),
    Rule("controller.kd", _non_negative, "a number >= 0 (1/s)"),
    Rule("circle.orientation", lambda v: v in ("horizontal", "vertical"), "horizontal or vertical"),
    Rule(
        "circle.radii",
        lambda v: isinstance(v, ListConfig | list) and len(v) > 0 and all(_positive(r) for r in v),
        "a non-empty list of numbers > 0 (m)",
    ),
    Rule("circle.centre", _vector(3), "3 numbers (m, relative to the plane's surface centre)"),
    Rule("circle.start_deg", _number, "a number (degrees; where on the circle a trajectory starts)"),
    Rule("circle.offset_range", _vector(3, _non_negative), "3 numbers >= 0 (m)"),
    Rule("circle.press_depth", _non_negative, "a number >= 0 (m)"),
    Rule("circle.waypoints", _at_least(3), "an integer >= 3"),
    Rule("ik.max_iterations", _at_least(1), "an integer >= 1"),
    Rule("ik.position_tolerance", _positive, "a number > 0 (m)"),
    Rule("ik.axis_tolerance", _positive, "a number > 0 (rad)"),
    Rule("ik.damping", _non_negative, "a number >= 0"),
    Rule("ik.step_limit", _positive, "a number > 0 (rad)"),
    Rule("ik.posture_gain", lambda v: _number(v) and 0 <= v <= 1, "a number in [0, 1]"),
    Rule("ik.nullspace_tolerance", _positive, "a number > 0 (rad)"),
    Rule("render.width", _at_least(1), "an integer >= 1 (pixels)"),
    Rule("render.height", _at_least(1), "an integer >= 1 (pixels)"),
    Rule("render.camera_offset", _vector(3), "3 numbers (m)"),
)


def validate_env(env_cfg: DictConfig, *, key_prefix: str = "env") -> None:
    """Raise ConfigError naming the first invalid key, its value and what is allowed.

    Args:
        env_cfg: an ``env`` config node.
        key_prefix: where the node sits in the user's config (``env`` for pgnn.generate,
            ``scenario.envs.<name>`` for pgnn.train), so the message names the key as typed.
    """
    for rule in RULES:
        value = OmegaConf.select(env_cfg, rule.key, default="<missing>")
        if value == "<missing>":
            raise ConfigError(f"{key_prefix}.{rule.key} is missing; expected {rule.allowed}")
        plain = OmegaConf.to_container(value) if isinstance(value, ListConfig) else value
        if not rule.check(value):
            raise ConfigError(f"{key_prefix}.{rule.key}={plain!r} is invalid: allowed {rule.allowed}")
    if env_cfg.cone.tip_radius >= env_cfg.cone.height:
        raise ConfigError(
            f"{key_prefix}.cone.tip_radius={env_cfg.cone.tip_radius!r} is invalid: must be smaller than "
            f"{key_prefix}.cone.height={env_cfg.cone.height!r}"
        )
    _validate_measured_observation(env_cfg, key_prefix)
    _validate_excitation(env_cfg, key_prefix)


def _validate_excitation(env_cfg: DictConfig, key_prefix: str) -> None:
    """``excitation`` (optional: none when missing): a known name; a dither's level and bandwidth."""
    name = OmegaConf.select(env_cfg, "excitation.name", default="none")
    if name not in EXCITATIONS:
        raise ConfigError(f"{key_prefix}.excitation.name={name!r} is invalid: allowed one of {list(EXCITATIONS)}")
    if name == "none":
        return
    limits = list(env_cfg.robot.torque_limits)
    level = OmegaConf.select(env_cfg, "excitation.level")
    if not (_vector(7, _non_negative)(level) and all(x < 0.1 * lim for x, lim in zip(level, limits, strict=True))):
        plain = OmegaConf.to_container(level) if isinstance(level, ListConfig) else level
        raise ConfigError(
            f"{key_prefix}.excitation.level={plain!r} is invalid: allowed 7 numbers >= 0 (N m, RMS per joint), "
            f"each below a tenth of its motor limit {key_prefix}.robot.torque_limits={limits!r}"
        )
    bandwidth = OmegaConf.select(env_cfg, "excitation.bandwidth_hz")
    low = 1.0 / (env_cfg.sim.settle_s + env_cfg.period_s)  # the lowest frequency of a trajectory's stream
    high = 0.5 / env_cfg.sim.timestep  # the simulation rate's Nyquist frequency
    if not (_number(bandwidth) and low <= bandwidth <= high):
        raise ConfigError(
            f"{key_prefix}.excitation.bandwidth_hz={bandwidth!r} is invalid: allowed a number in [{low:g}, {high:g}] "
            f"(Hz: from 1 / ({key_prefix}.sim.settle_s + {key_prefix}.period_s) to the Nyquist frequency of "
            f"{key_prefix}.sim.timestep)"
        )


def _validate_measured_observation(env_cfg: DictConfig, key_prefix: str) -> None:
    """The filter of a measured observation must fit the samples' Nyquist band and the settling phase."""
    observation = Observation.from_config(env_cfg.observation)
    if not observation.measured:
        return
    nyquist = env_cfg.sim.record_hz / 2
    if observation.lowpass_hz >= nyquist:
        raise ConfigError(
            f"{key_prefix}.observation.lowpass_hz={env_cfg.observation.lowpass_hz!r} is invalid: must be below the "
            f"{nyquist:g} Hz Nyquist frequency of {key_prefix}.sim.record_hz={env_cfg.sim.record_hz!r}"
        )
    needed = observation.margin_steps(env_cfg.sim.timestep) * env_cfg.sim.timestep
    if env_cfg.sim.settle_s < needed:
        raise ConfigError(
            f"{key_prefix}.sim.settle_s={env_cfg.sim.settle_s!r} is invalid with a measured observation: the "
            f"{observation.lowpass_hz:g} Hz filter needs >= {needed:g} s before the first sample"
        )


def validate_workers(workers: Any) -> None:
    if not _at_least(1)(workers):
        raise ConfigError(f"workers={workers!r} is invalid: allowed an integer >= 1")
