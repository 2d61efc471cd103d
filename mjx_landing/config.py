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
    shaping_k: float | None = None
    """Field weight of the shaping potential Phi in F = gamma Phi(t) - Phi(t-1); None:
    ``reward_k`` (the paper, Phi = phi). Potential-based, so the optimal policy stays the
    same; a larger value pulls harder towards the UGV."""
    shaping_discount: float | None = None
    """gamma of the shaping F = gamma Phi(t) - Phi(t-1); None: PPO's discount in training,
    the paper's 0.9 elsewhere."""
    tasks: tuple[tuple[float, float], ...] = C.TRAINING_TASKS
    """(speed m/s, turn rate rad/s) of each training task, balanced across environments."""
    task_jitter: tuple[float, float] = (0.0, 0.0)
    """Half-widths (m/s, rad/s) of a uniform perturbation of each training environment's
    task, drawn once per environment and kept (the UGV drives it, the policy observes it);
    (0, 0): the paper's exact tasks. Training only: evaluation uses the exact tasks."""


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Brax PPO hyper-parameters (see ``brax.training.agents.ppo.train``)."""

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
    """Hidden activation: relu (paper), tanh or swish."""
    num_evals: int = 10
    """Evaluations (and checkpoints) over the run, the first at step 0."""
    num_eval_envs: int = 576
    """Environments per evaluation (balanced over the tasks)."""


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
    progress_lines: int = 20
    """Progress lines between evaluations over the whole run, from Brax's training-metrics
    callback (training episodes' success, reward, steps/s); 0: a line per evaluation only."""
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
            max_grad_norm=None, num_evals=50, num_eval_envs=27,
        ),
        out="runs/paper",
    )


def _smoke() -> TrainConfig:
    return TrainConfig(
        env=EnvConfig(episode_length=20),
        ppo=PPOConfig(
            num_timesteps=2_000, num_envs=18, unroll_length=5, batch_size=18,
            num_minibatches=2, num_updates_per_batch=1, hidden_sizes=(32, 32), num_evals=2,
            num_eval_envs=9,
        ),
        out="runs/smoke",
    )


def env_kwargs_from_json(values: dict) -> dict:
    """``EnvConfig`` keyword arguments from their JSON form: its lists back to tuples."""
    env = dict(values)
    if "tasks" in env:
        env["tasks"] = tuple(tuple(t) for t in env["tasks"])
    if "task_jitter" in env:
        env["task_jitter"] = tuple(env["task_jitter"])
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
    # The paper's reward pays almost nothing for chasing a UGV that drives straight away
    # (README, "Results"). In a CPU A/B on the straight tasks, both with discount 0.99, a
    # 100x shaping potential learnt to land where the paper's did not
    # (docs/runs/cpu_straight_ab); on one H100 that landed in all 9 training tasks but not
    # the unseen one (docs/runs/h100_default_v2_seed0). A task jitter of half the spacing
    # between the tasks (README, "The task jitter and the unseen task") lands the unseen
    # task too: from scratch on one H100, 100 % on all 10 tasks in 7 min 56 s
    # (docs/runs/h100_default_v3_seed0). Five evaluations: each costs 9-29 s on a GPU.
    return TrainConfig(
        env=EnvConfig(shaping_k=0.1, task_jitter=(0.05, math.pi / 8)),
        ppo=PPOConfig(num_timesteps=50_000_000, discounting=0.99, num_evals=5),
    )


PRESETS = {
    "default": _default(),
    "paper": _paper(),
    "smoke": _smoke(),
}
