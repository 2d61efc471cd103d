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


def check_ranges(config: EnvConfig) -> None:
    """Raises ValueError (one line, naming the flag) for randomisation and start-pose
    ranges that ``randomize.draw`` cannot draw from. Pure Python: the command line checks
    it before JAX is imported."""
    def rng(name, value, low=-math.inf, integer=False, positive=False):
        if value is None:
            return
        text = " ".join(map(str, value))
        if (len(value) != 2 or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in value)
                or (integer and not all(float(x).is_integer() for x in value))):
            kind = "integers" if integer else "numbers"
            raise ValueError(f"--{name.replace('_', '-')} must be two {kind} LOW HIGH, got {text}")
        if value[0] > value[1]:
            raise ValueError(f"--{name.replace('_', '-')} {text}: the range's low end is above its high end")
        if value[0] < low or (positive and value[0] <= 0):
            bound = "positive" if positive else f">= {low:g}"
            raise ValueError(f"--{name.replace('_', '-')} {text}: must be {bound}")

    c = config
    rng("start_radius", c.start_radius, positive=True)
    rng("start_elevation", c.start_elevation, low=-math.pi / 2)
    if c.start_elevation[1] > math.pi / 2:
        raise ValueError("--start-elevation must lie within [-pi/2, pi/2] rad")
    rng("start_azimuth", c.start_azimuth)
    rng("action_delay", c.action_delay, low=0, integer=True)
    rng("obs_noise_pos", c.obs_noise_pos, low=0)
    rng("obs_noise_vel", c.obs_noise_vel, low=0)
    rng("mass_scale", c.mass_scale, positive=True)
    rng("thrust_scale", c.thrust_scale, positive=True)
    rng("wheel_friction", c.wheel_friction, positive=True)
    rng("command_change_steps", c.command_change_steps, low=0, integer=True)
    if c.task_box is not None:
        if len(c.task_box) != 2:
            raise ValueError("--task-box must be V_LOW V_HIGH W_LOW W_HIGH (m/s, rad/s)")
        rng("task_box", c.task_box[0])
        rng("task_box", c.task_box[1])
        if any(c.task_jitter):
            raise ValueError("--task-box and --task-jitter exclude each other: the box replaces "
                             "the tasks and their jitter")
    if not (isinstance(c.command_change_prob, (int, float)) and 0.0 <= c.command_change_prob <= 1.0):
        raise ValueError(f"--command-change-prob must lie within [0, 1], got {c.command_change_prob}")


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
    """Stop as soon as one evaluation lands at least this fraction of the episodes of every
    training task (the unseen task is reported, not used to stop); None: train all
    --num-timesteps."""
    eval_episodes: int = 64
    """Deterministic evaluation episodes per task (each training task and the unseen one),
    stepped inside the training batch; a new evaluation starts when one ends."""
    checkpoint_every: float = 60.0
    """Seconds of wall time between checkpoints of the whole training state (one is also
    written when the run ends or is stopped); 0: only then."""
    progress_seconds: float = 5.0
    """Seconds between progress lines (steps/s, ETA, training episodes' success); 0: one
    after every training step. Each finished evaluation prints a line too."""
    compile_cache: str = "~/.cache/mjx_landing/jax"
    """JAX persistent compilation cache ('' to disable)."""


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
    return dataclasses.replace(default, env=env, out="runs/robust")


PRESETS = {
    "default": _default(),
    "paper": _paper(),
    "smoke": _smoke(),
    "robust": _robust(),
}
"""Named starting points of ``train.py --preset``: ``default`` (a GPU from scratch),
``paper`` (the paper's PPO settings), ``smoke`` (a 1.5 min CPU check) and ``robust``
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


# --- Validation ------------------------------------------------------------------------
class ConfigError(ValueError):
    """A configuration a run cannot start with; its message is one line for the user."""


def distributed_requested(cfg: TrainConfig) -> bool:
    """True when ``cfg`` asks for a multi-process run (jax.distributed.initialize)."""
    return bool(cfg.distributed or cfg.coordinator or cfg.num_processes is not None
                or cfg.process_id is not None)


def check_launch(cfg: TrainConfig) -> None:
    """ConfigError for multi-host settings that cannot work (needs no JAX backend)."""
    if cfg.coordinator is not None:
        host, sep, port = cfg.coordinator.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"--coordinator must be HOST:PORT (process 0's address and a free "
                              f"port, e.g. 10.0.0.1:1234), got {cfg.coordinator!r}")
    if cfg.num_processes is not None and cfg.num_processes < 1:
        raise ConfigError(f"--num-processes must be at least 1, got {cfg.num_processes}")
    if cfg.process_id is not None and cfg.process_id < 0:
        raise ConfigError(f"--process-id must be 0 or more, got {cfg.process_id}")
    if (cfg.process_id is not None and cfg.num_processes is not None
            and cfg.process_id >= cfg.num_processes):
        raise ConfigError(f"--process-id {cfg.process_id} must be below --num-processes "
                          f"{cfg.num_processes} (ids run from 0)")
    if cfg.distributed:
        return  # JAX detects whatever is left unset
    launch = {"--coordinator": cfg.coordinator, "--num-processes": cfg.num_processes,
              "--process-id": cfg.process_id}
    missing = [flag for flag, value in launch.items() if value is None]
    if distributed_requested(cfg) and missing:
        given = [flag for flag in launch if flag not in missing]
        raise ConfigError(f"{' and '.join(given)} given without {' and '.join(missing)}: a "
                          "multi-host run needs all three (or --distributed True to let JAX "
                          "detect the rest from the cluster)")


def _positive(value) -> bool:
    return value > 0 and math.isfinite(value)


def check(cfg: TrainConfig, local_devices: int, processes: int, backend: str) -> None:
    """ConfigError for settings the trainer would reject with an assertion or worse.

    ``local_devices``: devices this process sees; ``processes``: processes in the run.
    """
    p, e = cfg.ppo, cfg.env
    flag = lambda name: "--" + name.replace("_", "-")
    for name in ("num_envs", "num_timesteps", "unroll_length", "batch_size", "num_minibatches",
                 "num_updates_per_batch"):
        if getattr(p, name) <= 0:
            raise ConfigError(f"{flag(name)} must be positive, got {getattr(p, name)}")
    if cfg.eval_episodes < 1:
        raise ConfigError(f"--eval-episodes must be at least 1, got {cfg.eval_episodes}")
    if cfg.devices is not None and cfg.devices < 1:
        raise ConfigError(f"--devices must be at least 1, got {cfg.devices}")
    if cfg.devices is not None and cfg.devices > local_devices:
        raise ConfigError(f"--devices {cfg.devices} asked for, but only {local_devices} "
                          f"{backend} device(s) are visible")
    n_dev = device_count(cfg, local_devices, processes)
    over = f"{n_dev} devices"
    if processes > 1:
        over += f" ({n_dev // processes} per process x {processes} processes)"
    if p.num_envs % n_dev:
        raise ConfigError(f"--num-envs {p.num_envs} does not divide evenly over {over}")
    if (p.batch_size * p.num_minibatches) % p.num_envs:
        raise ConfigError(f"--batch-size x --num-minibatches ({p.batch_size} x {p.num_minibatches}) "
                          f"must be a multiple of --num-envs {p.num_envs}")
    if p.batch_size % n_dev:  # each device's share is split into num_minibatches
        raise ConfigError(f"--batch-size {p.batch_size} does not divide evenly over {over}")
    eval_envs = cfg.eval_episodes * (len(e.tasks) + 1)
    if eval_envs % n_dev:
        raise ConfigError(f"--eval-episodes {cfg.eval_episodes} x {len(e.tasks) + 1} tasks "
                          f"({eval_envs} episodes) does not divide evenly over {over}")
    if p.activation not in ACTIVATIONS:
        raise ConfigError(f"--activation must be one of {', '.join(ACTIVATIONS)}, got {p.activation!r}")
    if any(h <= 0 for h in p.hidden_sizes):
        raise ConfigError(f"--hidden-sizes must be positive, got {' '.join(map(str, p.hidden_sizes))}")
    if not _positive(p.learning_rate):
        raise ConfigError(f"--learning-rate must be a positive number, got {p.learning_rate}")
    if not 0 < p.discounting <= 1:
        raise ConfigError(f"--discounting must be in (0, 1], got {p.discounting}")
    if cfg.target_success is not None and not 0 <= cfg.target_success <= 1:
        raise ConfigError(f"--target-success must be a fraction in [0, 1], got {cfg.target_success}")
    for name in ("checkpoint_every", "progress_seconds"):
        if not (getattr(cfg, name) >= 0 and math.isfinite(getattr(cfg, name))):
            raise ConfigError(f"{flag(name)} must be 0 or more seconds, got {getattr(cfg, name)}")
    if e.episode_length <= 0:
        raise ConfigError(f"--episode-length must be positive, got {e.episode_length}")
    for name in ("control_steps", "landing_steps"):
        if getattr(e, name) < 1:
            raise ConfigError(f"{flag(name)} must be at least 1, got {getattr(e, name)}")
    for name in ("physics_dt", "control_dt", "action_limit", "boundary"):
        if not _positive(getattr(e, name)):
            raise ConfigError(f"{flag(name)} must be a positive number, got {getattr(e, name)}")
    if substeps(e.control_dt, e.physics_dt) is None:
        raise ConfigError(f"--physics-dt {e.physics_dt} must divide --control-dt {e.control_dt} into whole steps")
    if not e.tasks:
        raise ConfigError("--tasks holds no task: give speed and turn rate pairs, e.g. --tasks 0.1 0 0.2 0.5")
    if not all(math.isfinite(x) for task in e.tasks for x in task):
        raise ConfigError(f"--tasks must be finite numbers, got {e.tasks}")
    if not all(x >= 0 and math.isfinite(x) for x in e.task_jitter):
        raise ConfigError(f"--task-jitter must be two numbers >= 0 (m/s, rad/s), got "
                          f"{' '.join(map(str, e.task_jitter))}")


def device_count(cfg: TrainConfig, local_devices: int, processes: int) -> int:
    """Devices the run trains on, over all processes."""
    per_process = local_devices if cfg.devices is None else min(cfg.devices, local_devices)
    return per_process * processes


def substeps(control_dt: float, physics_dt: float) -> int | None:
    """Physics steps per control step, or None when physics_dt does not divide control_dt."""
    n = round(control_dt / physics_dt)
    return n if n >= 1 and abs(n * physics_dt - control_dt) <= 1e-9 else None
