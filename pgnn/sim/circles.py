"""The circles the cone tip traces: seeded per-trajectory radii and centres, and desired paths.

Horizontal circles are ``[x0 + r cos t, y0 + r sin t, z0]``, vertical ones (in the y-z
plane) ``[a, y0 + r cos t, z0 + r sin t]``, with t = theta + start, theta in [0, 2 pi) the
angle travelled since the trajectory started and ``start`` (``env.circle.start_deg``) where
it starts: vertical circles start at the top (90 deg), in free motion, so that the first
recorded samples are not at a contact switch (the circle crosses the surface at 0 and
180 deg). Where a circle point lies
more than ``press_depth`` below the surface, it is raised vertically to exactly
``press_depth`` below it (measured along the normal): the desired path runs a few
millimetres under the surface wherever it should touch, so the controller presses the
cone onto the plane with a bounded force instead of driving it centimetres deep.
Vertical raising keeps the horizontal circle's projection onto the floor a circle.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pgnn.errors import ConfigError
from pgnn.sim.plane import Plane


@dataclasses.dataclass(frozen=True)
class Circle:
    """One trajectory's circle.

    Attributes:
        index: trajectory index within the environment.
        radius: metres.
        centre: (3,) world position of the circle centre, metres.
        orientation: "horizontal" (x-y plane) or "vertical" (y-z plane).
        start: angle of the starting point, radians.
    """

    index: int
    radius: float
    centre: np.ndarray
    orientation: str
    start: float = 0.0

    def points(self, theta: np.ndarray) -> np.ndarray:
        """(len(theta), 3) nominal circle points ``theta`` radians after the starting point."""
        theta = np.asarray(theta, dtype=float)
        c, s = np.cos(theta + self.start), np.sin(theta + self.start)
        zero = np.zeros_like(theta)
        if self.orientation == "horizontal":
            offsets = np.stack([c, s, zero], axis=1)
        else:
            offsets = np.stack([zero, c, s], axis=1)
        return self.centre + self.radius * offsets


def trajectory_radius(radii, index: int) -> float:
    """The circle radius of trajectory ``index``: the radii cycle through ``env.circle.radii`` by index."""
    return float(radii[index % len(radii)])


def sample_circles(circle_cfg, *, plane: Plane, n_trajectories: int, seed: int) -> list[Circle]:
    """The environment's circles: radii cycle through the set, centres get seeded uniform offsets.

    The nominal centre is given relative to the plane's surface centre (world axes), so
    moving or tilting the plane carries the circles with it.
    """
    rng = np.random.default_rng(seed)
    radii = list(circle_cfg.radii)
    base = plane.surface_centre + np.asarray(circle_cfg.centre, dtype=float)
    spread = np.asarray(circle_cfg.offset_range, dtype=float)
    offsets = rng.uniform(-1.0, 1.0, size=(n_trajectories, 3)) * spread
    return [
        Circle(
            index=i,
            radius=trajectory_radius(radii, i),
            centre=base + offsets[i],
            orientation=circle_cfg.orientation,
            start=float(np.deg2rad(circle_cfg.start_deg)),
        )
        for i in range(n_trajectories)
    ]


def desired_tip_path(circle: Circle, *, plane: Plane, waypoints: int, press_depth: float) -> np.ndarray:
    """(waypoints, 3) desired tip positions, clamped to at most ``press_depth`` under the surface.

    Raises:
        ConfigError: a point that should touch the plane lies outside its face.
    """
    theta = np.linspace(0.0, 2.0 * np.pi, waypoints, endpoint=False)
    points = circle.points(theta)
    depth = plane.signed_distance(points)
    below = depth < -press_depth
    # Raise vertically by dz so that the normal distance becomes -press_depth: dz * n_z = -press_depth - depth.
    points[below, 2] += (-press_depth - depth[below]) / plane.normal[2]
    touching = plane.signed_distance(points) < 0
    off = touching & ~plane.on_face(points)
    if off.any():
        k = int(np.flatnonzero(off)[0])
        raise ConfigError(
            f"trajectory {circle.index}: waypoint {k} at {np.round(points[k], 4).tolist()} should touch the plane "
            f"but lies outside its face (plane centre {plane.centre.tolist()}, size {plane.size.tolist()}); "
            "move env.plane.pos or env.circle.centre, or shrink the radii/offsets"
        )
    return points
