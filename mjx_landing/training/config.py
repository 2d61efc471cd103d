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

    physics_dt: float = 0.02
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
    start_radius: tuple[float, float] = (3.0, 3.0)
    """(low, high) start distance from the landing-area centre, m, drawn uniformly per
    episode; (3, 3): the paper's fixed 3 m. A single number x means (x, x)."""
    start_elevation: tuple[float, float] = (math.pi / 8, math.pi / 8)
    """(low, high) start elevation angle above the horizontal, rad, uniform per episode;
    the paper: pi/8."""
    start_azimuth: tuple[float, float] = (math.pi / 2, math.pi / 2)
    """(low, high) start azimuth from +x, rad, uniform per episode; the paper: pi/2 (on the
    UGV's left, +y); (0, 2 pi): any direction."""
    start_deviation: float = 0.2
    """Half-width of the uniform random deviation added to each start coordinate, m (after
    the radius, elevation and azimuth)."""
    reward_k: float = 0.001
    """k of eq. 4."""
    r_dock: float = 30.0
    """R_dock of eq. 4, given on the landing step."""
    shaping_k: float | None = None
    """Field weight of the shaping potential Phi in F = gamma Phi(t) - Phi(t-1); None:
    ``reward_k`` (the paper, Phi = phi). Potential-based, so the optimal policy stays the
    same; a larger value pulls harder towards the UGV."""
    shaping_discount: float | None = None
    """gamma of the shaping F = gamma Phi(t) - Phi(t-1); None: the discount of the PPO
    that trains with it (``shaping_discount_of``)."""
    tasks: tuple[tuple[float, float], ...] = C.TRAINING_TASKS
    """(speed m/s, turn rate rad/s) of each training task, balanced across environments."""
    task_jitter: tuple[float, float] = (0.0, 0.0)
    """Half-widths (m/s, rad/s) of a uniform perturbation of each training environment's
    task, drawn once per environment and kept (the UGV drives it, the policy observes it);
    (0, 0): the paper's exact tasks. Training only: evaluation uses the exact tasks."""

    # --- Per-episode randomisation (mjx_landing/randomize.py), drawn on every reset. -----
    # None (the default and every preset but "robust"): off, the code path is not even
    # traced, so the episode is today's bit for bit; a (low, high) range of zero width at
    # the nominal value gives the same episode through the randomised path (tested).
    action_delay: tuple[int, int] | None = None
    """(low, high) action latency K, policy steps, drawn uniformly from {low, ..., high} per
    episode: the offset applied at step t is the one the policy output at step t - K (zero
    offsets, i.e. hold position, for the first K steps). None: no delay line."""
    obs_noise_pos: tuple[float, float] | None = None
    """(low, high) standard deviation of Gaussian noise on the observed relative position,
    m: the sigma is drawn uniformly per episode, the noise anew every policy step. Reward,
    termination and metrics use the true state; the task command is never noisy. None: off."""
    obs_noise_vel: tuple[float, float] | None = None
    """(low, high) standard deviation of Gaussian noise on the observed relative velocity,
    m/s, as obs_noise_pos. None: off."""
    mass_scale: tuple[float, float] | None = None
    """(low, high) factor on the drone's mass and rotational inertia, uniform per episode;
    the PID keeps its nominal mass (so a heavier drone sags). None: off."""
    thrust_scale: tuple[float, float] | None = None
    """(low, high) factor on the rotors' thrust coefficient (with it, their drag torque),
    uniform per episode; the PID keeps its nominal kf. None: off."""
    wheel_friction: tuple[float, float] | None = None
    """(low, high) sliding friction coefficient of the four tyre-floor contacts, uniform per
    episode (the model's own: 0.8). None: the model's."""
    task_box: tuple[tuple[float, float], tuple[float, float]] | None = None
    """((v_low, v_high) m/s, (w_low, w_high) rad/s): each episode's task is drawn uniformly
    from this box on reset (training, Brax's ``reset``) instead of from ``tasks``, and a
    command change draws its new task from it. Excludes task_jitter. None: the ``tasks``."""
    command_change_prob: float = 0.0
    """Probability that an episode has one command change: at a random policy step
    (command_change_steps) the UGV switches to a new task (from task_box, else another of
    ``tasks``) and the observation shows the new command. 0: never."""
    command_change_steps: tuple[int, int] = (5, 40)
    """(low, high) policy step of the command change, uniform (inclusive); the default, 1-8
    s into the episode, comes before most landings (6-9 s at the nominal start)."""

    def __post_init__(self):
        for name in ("start_radius", "start_elevation", "start_azimuth"):  # x -> (x, x)
            value = getattr(self, name)
            if isinstance(value, (int, float)):
                object.__setattr__(self, name, (float(value), float(value)))


ACTIVATIONS = ("relu", "tanh", "swish")
"""Hidden-layer activations a policy may use (``PPOConfig.activation``)."""


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters (Brax's loss and networks; ``mjx_landing.ppo``)."""

    num_timesteps: int = 30_000_000
    """Environment (policy) steps to train for."""
    num_envs: int = 8192
    """Parallel environments (split evenly over the devices)."""
    unroll_length: int = 20
    """Policy steps per environment between updates."""
    batch_size: int = 512
    """Trajectories of ``unroll_length`` per minibatch."""
    num_minibatches: int = 32
    """Minibatches per update; batch_size * num_minibatches must be a multiple of num_envs."""
    num_updates_per_batch: int = 4
    """Passes over each batch of experience."""
    learning_rate: float = 3e-4
    """Adam learning rate."""
    entropy_cost: float = 1e-2
    """Entropy bonus weight."""
    discounting: float = 0.97
    """PPO discount gamma."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clipping_epsilon: float = 0.3
    """PPO ratio clip epsilon."""
    reward_scaling: float = 1.0
    """Multiplier on rewards before the loss."""
    max_grad_norm: float | None = 1.0
    """Global gradient-norm clip (None: no clip)."""
    normalize_observations: bool = True
    """Running mean/std normalisation of observations (exported with the policy)."""
    hidden_sizes: tuple[int, ...] = (256, 256)
    """Hidden layers of the policy and value MLPs (the paper: 2 x 256)."""
    activation: str = "relu"
    """Hidden activation: one of ACTIVATIONS (relu: the paper)."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run: a preset's environment and PPO settings, seed and output."""

    env: EnvConfig = EnvConfig()
    ppo: PPOConfig = PPOConfig()
    seed: int = 0
    """PRNG seed for networks, start poses and exploration."""
    out: str = "runs/latest"
    """Run folder: config.json, metrics.jsonl, policy.npz, checkpoints/."""
    devices: int | None = None
    """Local devices to train on, per process (default: all); the environments, and each
    minibatch, are split evenly over the devices of every process."""
    coordinator: str | None = None
    """Multi-host: HOST:PORT where process 0 runs JAX's coordinator, the same on every
    process; with --num-processes and --process-id, jax.distributed.initialize is called
    before JAX starts."""
    num_processes: int | None = None
    """Multi-host: number of processes in the run (usually one per host)."""
    process_id: int | None = None
    """Multi-host: this process's index, 0 to num_processes - 1; only process 0 writes the
    run folder (config.json, metrics.jsonl, policy.npz, checkpoints)."""
    distributed: bool = False
    """Multi-host: call jax.distributed.initialize() and let JAX detect what --coordinator,
    --num-processes and --process-id leave unset (Slurm, Open MPI, TPU pods, or the
    JAX_COORDINATOR_ADDRESS environment variable)."""
    tensorboard: bool = False
    """Also write TensorBoard event files to RUN_DIR/tensorboard (evaluation and training
    metrics, by env step)."""
    resume: str | None = None
    """Run folder to continue from its last checkpoint: its config.json gives every default
    (flags such as --num-timesteps override it); the step count continues."""
    target_success: float | None = None
    """Stop at the first evaluation in which every training task shows this success: its
    landings pass the one-sided binomial test of ``mjx_landing.stop_rule`` (a task 3 points
    under the target passes an evaluation with probability <= 5 %); the unseen task is
    reported, never waited on. None: train all --num-timesteps."""
    eval_episodes: int = 96
    """Deterministic evaluation episodes per task (each training task and the unseen one),
    stepped inside the training batch; a new evaluation starts when one ends."""
    eval_episodes_per_row: int = 4
    """Evaluation episodes each evaluation environment runs back to back, assigned before
    the evaluation starts (so short episodes are not favoured): ceil(eval_episodes / this)
    environments per task ride in the batch."""
    eval_conditions: str = "nominal"
    """What the evaluation's episodes draw: "nominal" (every randomisation off, the paper's
    start pose: the paper and default presets) or "training" (the start poses, latency,
    noise, mass, thrust, friction and command changes the run trains with). Either way the
    tasks are the listed ones and the unseen one, and every evaluation starts from the
    same keys, so successive evaluations compare like with like."""
    checkpoint_every: float = 60.0
    """Seconds of wall time between checkpoints of the whole training state (one is also
    written when the run ends or is stopped); 0: only then."""
    progress_seconds: float = 5.0
    """Seconds between progress lines (steps/s, ETA, training episodes' success); 0: one
    after every training step. Each finished evaluation prints a line too."""
    compile_cache: str = "~/.cache/mjx_landing/jax"
    """JAX persistent compilation cache ('' to disable)."""


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """``eval.py``: evaluation of an exported policy (``mjx_landing.evaluation``)."""

    policy: str = "policies/landing.npz"
    """Path of the policy.npz to evaluate."""
    episodes: int | None = None
    """Episodes per task, each with its own random start deviation (default 32; with
    --suite, the suite's: robust 32, robust-ci 8)."""
    tasks: str | None = None
    """Tasks as "v,w;v,w" (m/s, rad/s); default: the 9 training tasks and the unseen one
    (with --suite: the suite's tasks for every condition but the task grid)."""
    suite: str | None = None
    """Run a suite of conditions, a table row each, instead of one: "robust" (issue 15:
    nominal, wide start poses, delay 1 and 2, noise 0.05, mass 0.8 and 1.2, thrust 0.9 and
    1.1, friction 0.5, a command change, a grid over the task box; sized for a GPU) or
    "robust-ci" (the same conditions on 3 tasks, 8 episodes, a 3 x 3 grid: what CI runs on
    a CPU). --json writes every condition's per-task rows, --plots a summary PNG."""
    conditions: str | None = None
    """With --suite: the conditions to run, comma-separated (default: all of the suite's)."""
    seed: int = 0
    """PRNG seed of the start deviations."""
    json: str | None = None
    """Write the per-task results to this JSON file (with --suite: every condition's, see
    mjx_landing/suite.py)."""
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
    compile_cache: str = "~/.cache/mjx_landing/jax"
    """JAX persistent compilation cache ('' to disable): a repeated evaluation skips XLA."""


def _paper() -> TrainConfig:
    # RLlib's batch of 4096 transitions from 27 workers: 27 envs x 8 steps x 19 minibatches
    # = 4104 transitions per iteration, 30 SGD passes (RLlib's default), lr 5e-6 (Adam:
    # Brax has no plain SGD), gamma 0.9, clip 0.3, 12 000 iterations.
    return TrainConfig(
        ppo=PPOConfig(
            num_timesteps=12_000 * 4104, num_envs=27, unroll_length=8, batch_size=27,
            num_minibatches=19, num_updates_per_batch=30, learning_rate=5e-6,
            entropy_cost=0.0, discounting=0.9, gae_lambda=1.0, clipping_epsilon=0.3,
            max_grad_norm=None,
        ),
        out="runs/paper", eval_episodes=3,
    )


def _smoke() -> TrainConfig:
    return TrainConfig(
        env=EnvConfig(episode_length=20),
        ppo=PPOConfig(
            num_timesteps=2_000, num_envs=18, unroll_length=5, batch_size=18,
            num_minibatches=2, num_updates_per_batch=1, hidden_sizes=(32, 32),
        ),
        out="runs/smoke", eval_episodes=1, checkpoint_every=0.0,
    )


def _tuples(value):
    """JSON lists (nested) back to the tuples they were written from."""
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


def env_kwargs_from_json(values: dict) -> dict:
    """``EnvConfig`` keyword arguments from their JSON form: its lists back to tuples.

    A config written before a field existed simply lacks it (the field's default, off for
    every randomisation); the start pose's old single numbers become (x, x) ranges."""
    env = {k: _tuples(v) for k, v in values.items()}
    for name in ("start_radius", "start_elevation", "start_azimuth"):
        if isinstance(env.get(name), (int, float)):
            env[name] = (float(env[name]), float(env[name]))
    return env


def train_config_from_dict(data: dict) -> TrainConfig:
    """The TrainConfig a run folder's config.json holds (``dataclasses.asdict`` of one).

    Raises ValueError, with a one-line message, for keys this version does not know.
    """
    def build(cls, values: dict, where: str):
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"{where} holds unknown setting(s) {', '.join(unknown)}")
        return cls(**values)

    data = dict(data)
    env = env_kwargs_from_json(data.pop("env", {}))
    ppo = dict(data.pop("ppo", {}))
    if "hidden_sizes" in ppo:
        ppo["hidden_sizes"] = tuple(ppo["hidden_sizes"])
    return build(TrainConfig, {**data, "env": build(EnvConfig, env, "config.json 'env'"),
                               "ppo": build(PPOConfig, ppo, "config.json 'ppo'")}, "config.json")


def _default() -> TrainConfig:
    # Why each value: README, "How the default got here".
    return TrainConfig(
        env=EnvConfig(shaping_k=0.1, task_jitter=(0.05, math.pi / 8)),
        ppo=PPOConfig(num_timesteps=50_000_000, discounting=0.99),
        target_success=0.95,
    )


def _robust() -> TrainConfig:
    # Issue 15: every randomisation of randomize.py on, over the ranges a deployed policy
    # should survive. PPO settings: the default preset's, untuned for this harder task.
    # The start radius reaches 5 m (plus the 0.2 m deviation per axis, up to 5.35 m), so
    # the boundary moves from 5 to 6 m: no episode may start out of bounds. The task box
    # replaces the 9 tasks and their jitter.
    default = _default()
    env = dataclasses.replace(
        default.env,
        start_radius=(1.5, 5.0), start_elevation=(0.15, 1.2), start_azimuth=(0.0, 2 * math.pi),
        boundary=6.0, task_jitter=(0.0, 0.0), action_delay=(0, 2),
        obs_noise_pos=(0.0, 0.05), obs_noise_vel=(0.0, 0.05), mass_scale=(0.8, 1.2),
        thrust_scale=(0.9, 1.1), wheel_friction=(0.5, 1.0), task_box=((0.0, 0.4), (-1.0, 1.0)),
        command_change_prob=0.5,
    )
    # Judged under the conditions it trains for, and to issue 15's bar for every condition.
    return dataclasses.replace(default, env=env, out="runs/robust", eval_conditions="training",
                               target_success=0.9)


PRESETS = {
    "default": _default(),
    "paper": _paper(),
    "smoke": _smoke(),
    "robust": _robust(),
}
"""Named starting points of ``train.py --preset``: ``default`` (a GPU from scratch),
``paper`` (the paper's PPO settings), ``smoke`` (a CPU check in under a minute) and ``robust``
(issue 15: every randomisation on; the default's PPO settings, untuned for it). Only
``robust`` randomises anything beyond the default's task jitter."""


PAPER_DISCOUNT = 0.9
"""The paper's gamma: the shaping discount of an environment no PPO trains with."""


def shaping_discount_of(env: EnvConfig, ppo_discount: float = PAPER_DISCOUNT) -> EnvConfig:
    """``env`` with a concrete shaping discount: its own, or where None the discount of the
    PPO that trains with it (potential-based shaping leaves the optimal policy alone only
    with PPO's own gamma), the paper's 0.9 where none does (evaluation)."""
    if env.shaping_discount is not None:
        return env
    return dataclasses.replace(env, shaping_discount=ppo_discount)


EVAL_CONDITIONS = ("nominal", "training")
"""``TrainConfig.eval_conditions``' choices."""


def eval_rows_per_task(cfg: TrainConfig) -> int:
    """Evaluation environments of each task: ``eval_episodes`` run
    ``eval_episodes_per_row`` at a time (the last rows may run one fewer)."""
    return -(-cfg.eval_episodes // cfg.eval_episodes_per_row)


def num_eval_envs(cfg: TrainConfig) -> int:
    """Evaluation environments stepped beside the training batch, over every task (the
    training tasks and the unseen one)."""
    return eval_rows_per_task(cfg) * (len(cfg.env.tasks) + 1)


def physics_steps_per_env_step(env: EnvConfig) -> int:
    """Physics steps in one policy step of ``env`` (whose timesteps validation has checked)."""
    return env.control_steps * substeps(env.control_dt, env.physics_dt)


def substeps(control_dt: float, physics_dt: float) -> int | None:
    """Physics steps per control step, or None when physics_dt does not divide control_dt."""
    n = round(control_dt / physics_dt)
    return n if n >= 1 and abs(n * physics_dt - control_dt) <= 1e-9 else None
