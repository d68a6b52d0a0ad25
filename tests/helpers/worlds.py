"""A few short trajectories simulated as the data generation simulates them, without a dataset on disk."""

from __future__ import annotations

import numpy as np

from pgnn.sim import build_scene, plan_joint_path, rollout, sample_circles


def simulated(env, n_trajectories: int):
    """The scene, circles, each trajectory's recorded arrays and those arrays concatenated, for ``env``."""
    scene = build_scene(env)
    circles = sample_circles(env.circle, plane=scene.plane, n_trajectories=n_trajectories, seed=int(env.seed))
    recorded = []
    for circle in circles:
        q_way, q_start = plan_joint_path(scene, circle, env)
        recorded.append(rollout(scene, circle, env, q_waypoints=q_way, q_start=q_start)[0])
    arrays = {k: np.concatenate([r[k] for r in recorded]) for k in recorded[0]}
    return scene, circles, recorded, arrays
