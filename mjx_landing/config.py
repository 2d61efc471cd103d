"""Typed configuration: one frozen dataclass per concern, a docstring per field.

``train.py`` builds its command line from ``TrainConfig`` (tyro); presets are plain
instances, so nothing is written twice.
"""

import dataclasses
import math

from mjx_landing import constants as C


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The landing task (paper Sec. IV-V; the numbers it leaves open are our choices)."""

    physics_dt: float = 0.01
    """MuJoCo integration timestep, s (the largest that passes the physics tests)."""
    control_dt: float = 0.02
    """Cascade-PID and UGV-drive interval, s (the paper's dt_sim)."""
    control_steps: int = 10
    """Control intervals per policy step (dt_policy = 0.2 s)."""
    action_limit: float = 0.2
    """Largest position offset per axis, m; the policy's action in [-1, 1] is scaled by it."""
    episode_length: int = 400
    """T_max, policy steps; reaching it is a truncation, not a failure."""
    landing_steps: int = 2
    """t_land in policy steps: continuous contact with the inner area needed to land."""
    boundary: float = 5.0
    """d_boundary, m: farther than this from the landing-area centre is out of bounds."""
    start_radius: float = 3.0
    """Start distance from the landing-area centre, m."""
    start_elevation: float = math.pi / 8
    """Start elevation angle, rad."""
    start_azimuth: float = math.pi / 2
    """Start azimuth angle from +x, rad (pi/2: on the UGV's left, +y)."""
    start_deviation: float = 0.2
    """Half-width of the uniform random deviation added to each start coordinate, m."""
    reward_k: float = 0.001
    """k of eq. 4."""
    r_dock: float = 30.0
    """R_dock of eq. 4, given on the landing step."""
    shaping_discount: float = 0.9
    """gamma of the shaping term F = gamma phi(t) - phi(t-1); presets keep it equal to PPO's."""
    tasks: tuple[tuple[float, float], ...] = C.TRAINING_TASKS
    """(speed m/s, turn rate rad/s) of each training task, balanced across environments."""
