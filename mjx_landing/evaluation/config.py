"""``mjx-landing-eval``'s (``eval.py``'s) configuration: ``EvalConfig``, a docstring per field."""

import dataclasses

from mjx_landing import runtime


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Evaluate an exported policy per task (or under a suite of conditions): success rate,
    landing time and error in a table; each new tasks x episodes shape compiles once."""

    policy: str | None = None
    """Path of the policy.npz to evaluate (default: the shipped default-preset policy, the
    package's ``landing.npz``; the checkout's policies/landing.npz)."""
    episodes: int | None = None
    """Episodes per task, each with its own random start deviation (default 32; with
    --suite, the suite's: robust 32, robust-ci 8)."""
    tasks: str | None = None
    """Tasks as "v,w;v,w" (m/s, rad/s); default: the 9 training tasks and the unseen one
    (with --suite: the suite's tasks for every condition but the task grid)."""
    suite: str | None = None
    """Run a suite of conditions, a table row each, instead of one: "robust" (nominal, wide
    start poses, delay 1 and 2, noise 0.05, mass 0.8 and 1.2, thrust 0.9 and 1.1, friction
    0.5, a command change, ground effect x 1.5, drag x 2, a 0.02 s motor lag, a grid over
    the task box; sized for a GPU) or
    "robust-ci" (the same conditions on 3 tasks, 8 episodes, a 3 x 3 grid: what CI runs on
    a CPU). --json writes every condition's per-task rows, --plots a summary PNG."""
    conditions: str | None = None
    """With --suite: the conditions to run, comma-separated (default: all of the suite's)."""
    seed: int = 0
    """PRNG seed of the start deviations."""
    json: str | None = None
    """Write the per-task results to this JSON file (with --suite: every condition's, see
    evaluation/suite.py)."""
    plots: str | None = None
    """Write top-view trajectory plots (paper Fig. 5) into this folder (with --suite: the
    summary PNG, SUITE_suite.png)."""
    episode_length: int | None = None
    """Policy steps per episode (T_max); default: the policy's training value."""
    grid: str | None = None
    """Evaluate a grid of tasks instead of --tasks: "V0:V1:N,W0:W1:M" is N speeds from V0 to
    V1 m/s by M turn rates from W0 to W1 rad/s; "default" is 0:0.4:9,-1:1:9 (training covers
    0.1-0.3 m/s, +-0.785 rad/s). Writes a success heatmap and its data (--grid-out). With
    --suite: the grid of its task-grid condition."""
    grid_out: str = "success_grid"
    """Path prefix of the --grid results: PREFIX.png (heatmap) and PREFIX.json."""
    start_radius: str | None = None
    """Start distance from the landing-area centre, m: "R", or "R0:R1" drawn uniformly per
    episode (default: the training value); the start deviation is added as in training."""
    start_elevation: str | None = None
    """Start elevation angle, rad: "E" or a uniform range "E0:E1" (default: training's)."""
    start_azimuth: str | None = None
    """Start azimuth from +x, rad: "A" or a uniform range "A0:A1" (default: training's)."""
    action_delay: int = 0
    """Latency K in policy steps: the action applied at step t is the one the policy computed
    at step t-K; before that, zero offsets (hold position). (EnvConfig.action_delay (K, K).)"""
    obs_noise: float = 0.0
    """Standard deviation of Gaussian noise on the relative position (m) and velocity (m/s)
    observations, drawn anew every policy step; the task command stays exact.
    (EnvConfig.obs_noise_pos and obs_noise_vel (SIGMA, SIGMA).)"""
    ground_effect: bool = False
    """Ground effect over the floor and the deck on (EnvConfig.ground_effect); a policy
    trained with it has it on without this flag."""
    drag: bool = False
    """Rotor drag on (EnvConfig.rotor_drag); a policy trained with it has it on anyway."""
    motor_tau: float | None = None
    """The rotors' time constant, s (EnvConfig.motor_tau; Crazyflie 2.x: 0.005). None: the
    policy's (instant rotors unless it trained with a lag)."""
    still_air: bool = False
    """Evaluate in still air -- no ground effect, no rotor drag, instant rotors (the paper's
    physics) -- even a policy trained with the air near the deck on (the default preset's)."""
    video: str | None = None
    """Render the first episode of each task into this MP4, a frame per control interval
    (the states the physics ran through), the camera keeping drone and deck in view.
    MUJOCO_GL picks the OpenGL backend; unset: egl on a GPU machine, osmesa on a CPU."""
    video_fps: int = 50
    """Video frames per second, played in real time: the control rate (1 / control_dt, 50
    Hz) or a divisor of it (25, 10, 5, ...: every 2nd, 5th, 10th control interval)."""
    video_width: int = 640
    """Video frame width, pixels (even)."""
    video_height: int = 480
    """Video frame height, pixels (even)."""
    compile_cache: str = runtime.COMPILE_CACHE
    """JAX persistent compilation cache ('' to disable): a repeated evaluation skips XLA."""
