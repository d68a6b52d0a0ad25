"""The simulated world: the MuJoCo scene (Panda, cone end effector, plane), the computed-torque
controller, IK-planned circles, rollouts and how they are observed, and the preview renderer.

``pgnn.data`` builds datasets from this package's public names only (below); everything else
is internal to the simulation.
"""

from pgnn.sim.circles import Circle, sample_circles
from pgnn.sim.evaluation import evaluate_model
from pgnn.sim.harness import Predict, mujoco_predictor
from pgnn.sim.observation import KINDS as OBSERVATION_KINDS
from pgnn.sim.observation import Observation
from pgnn.sim.preview import render_preview
from pgnn.sim.rigid_body import rigid_body_qdd
from pgnn.sim.rollout import SAMPLE_FIELDS, plan_joint_path, rollout, rollouts, simulation_steps, step_counts
from pgnn.sim.scene import FRICTION_CONES, INTEGRATORS, Scene, build_scene

__all__ = [
    "FRICTION_CONES",
    "INTEGRATORS",
    "OBSERVATION_KINDS",
    "SAMPLE_FIELDS",
    "Circle",
    "Observation",
    "Predict",
    "Scene",
    "build_scene",
    "evaluate_model",
    "mujoco_predictor",
    "plan_joint_path",
    "render_preview",
    "rigid_body_qdd",
    "rollout",
    "rollouts",
    "sample_circles",
    "simulation_steps",
    "step_counts",
]
