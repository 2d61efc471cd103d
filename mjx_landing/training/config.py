"""Training's configuration: ``PPOConfig`` and ``TrainConfig`` (a docstring per field), the
presets, and a run folder's config.json read back.

``train.py`` builds its command line from ``TrainConfig`` (tyro); presets are plain
instances, so nothing is written twice. The task's own settings are
``mjx_landing.task.config.EnvConfig``, nested here as ``TrainConfig.env``.
"""

import dataclasses
import math
from typing import Literal

from mjx_landing import constants as C
from mjx_landing import runtime
from mjx_landing.task.config import EnvConfig, env_kwargs_from_json, shaping_discount_of, tuples_from_json


class ConfigError(ValueError):
    """A configuration a run cannot start with; its message is one line for the user."""


Activation = Literal["relu", "tanh", "swish"]
"""The hidden activations a policy file may name (``policy.inference.ACTIVATIONS``; a test
checks that the two agree)."""


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters (Brax's loss and networks; ``mjx_landing.training.ppo``)."""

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
    """Adam learning rate (at step 0, with ``learning_rate_final``)."""
    learning_rate_final: float | None = None
    """Learning rate at ``num_timesteps``, reached linearly from ``learning_rate`` (a function
    of the step, so a resumed run continues the schedule; an input of the compiled step, so
    no new compile; logged as ``training/learning_rate`` at each evaluated policy's step).
    None: constant."""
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
    sgd_precision: Literal["tensorfloat32", "highest"] = "tensorfloat32"
    """Matmul precision of the SGD's forward and backward passes (``jax.default_matmul_precision``;
    a GPU's tensor cores at "tensorfloat32", ignored on a CPU). Acting, the evaluation and the
    physics always run at "highest", as the exported policy does."""
    normalize_observations: bool = True
    """Running mean/std normalisation of observations (exported with the policy)."""
    staggered_starts: bool = False
    """Start each training environment's first episode at a random step of the time limit
    (``task.wrappers.StaggeredStarts``), so the batch's episodes do not time out together;
    the evaluation's episodes start at step 0."""
    hidden_sizes: tuple[int, ...] = (256, 256)
    """Hidden layers of the policy and value MLPs (the paper: 2 x 256)."""
    activation: Activation = "relu"
    """Hidden activation (relu: the paper)."""
    initial_action_std: float | None = None
    """None (and ``initial_action_mean`` None): every policy layer starts as Brax draws it
    (lecun-uniform), so the first actions' mean and spread depend on the seed. A number in
    (0, 10]: the last layer's weights start 100 times smaller and its bias sets this std
    (before tanh; past 10 tanh saturates), so every seed starts in every state from actions of
    this spread, of mean ``initial_action_mean`` or about 0 (docs/training.md, "The first
    policy")."""
    initial_action_mean: tuple[float, ...] | None = None
    """None: as ``initial_action_std`` says. One number in (-1, 1) per action (offset x, y, z as
    fractions of the action limit): the last layer starts 100 times smaller and its bias sets
    this mean (tanh of the loc), so every seed starts in every state from these offsets (a
    negative z: descending); the std is ``initial_action_std``, or 0.69 unset."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run: a preset's environment and PPO settings, seed and output."""

    env: EnvConfig = EnvConfig()
    ppo: PPOConfig = PPOConfig()
    seed: int = 0
    """PRNG seed for networks, start poses and exploration."""
    out: str | None = None
    """Run folder: config.json, metrics.jsonl, policy.npz, checkpoints/, train.log. None: a
    new folder runs/{preset}-s{seed}-{YYYYmmdd-HHMMSS}, with runs/latest pointing at it. An
    existing folder that holds files is refused (unless --overwrite or --resume)."""
    overwrite: bool = False
    """Empty an existing run folder given as --out before training into it (its metrics,
    checkpoints, TensorBoard events and all); without it such a folder is refused."""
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
    distributed_timeout: float = 300.0
    """Multi-host: seconds to wait for every process to join the run at its start, and for a
    process that stopped answering (a dead host) before the others end with an error."""
    tensorboard: bool = False
    """Also write TensorBoard event files to RUN_DIR/tensorboard (evaluation and training
    metrics, by env step)."""
    resume: str | None = None
    """Run folder to continue from its last checkpoint: its config.json gives every default
    (flags such as --num-timesteps override it); the step count continues."""
    target_success: float | None = None
    """Stop at the first evaluation in which every training task shows this success: its
    landings pass the one-sided binomial test of ``training.stop_rule`` (a task
    --target-margin under the target passes an evaluation with probability <= 5 %); the
    unseen task is reported, never waited on. None: train all --num-timesteps."""
    target_margin: float = 0.03
    """The stop rule's margin: a training task whose true success is this far under
    --target-success passes an evaluation with probability <= 5 %, one further under less
    often. At 0.95 and 96 episodes, 0.03 needs 93 landings of 96, 0 needs 95 (each task is then
    at the target or above with 95 % confidence per evaluation, at the cost of more steps;
    the default preset's, docs/training.md)."""
    target_confirmations: int = 1
    """Passing evaluations of one policy that end the run: after a pass, the same snapshot
    is judged again on start poses of its own until C have passed (a failure sends the
    next evaluation to the newest snapshot), so a pass by luck in one of a run's many
    evaluations does not end it: a task at the margin passes C with probability
    <= 0.05 ** C. The run's policy is that snapshot."""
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
    compile_cache: str = runtime.COMPILE_CACHE
    """JAX persistent compilation cache ('' to disable)."""

    @property
    def training_env(self) -> EnvConfig:
        """``env`` as PPO trains in it: a shaping discount left None is PPO's own (shaping
        leaves the optimal policy alone only with the discount of the PPO that trains)."""
        return shaping_discount_of(self.env, self.ppo.discounting)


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
        eval_episodes=3,
    )


def _smoke() -> TrainConfig:
    return TrainConfig(
        env=EnvConfig(episode_length=20),
        ppo=PPOConfig(
            num_timesteps=2_000, num_envs=18, unroll_length=5, batch_size=18,
            num_minibatches=2, num_updates_per_batch=1, hidden_sizes=(32, 32),
        ),
        eval_episodes=1, checkpoint_every=0.0,
    )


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
    ppo = {k: tuples_from_json(v) for k, v in data.pop("ppo", {}).items()}
    return build(TrainConfig, {**data, "env": build(EnvConfig, env, "config.json 'env'"),
                               "ppo": build(PPOConfig, ppo, "config.json 'ppo'")}, "config.json")


def _default() -> TrainConfig:
    # Why each value: docs/history.md, "How the default got here" (the first policy descends:
    # from Brax's draw, a seed whose first policy climbed rarely reached the target). The air
    # near the deck is on: the shipped policy, trained without it, still lands every task
    # with it (README, Robustness).
    return TrainConfig(
        env=EnvConfig(shaping_k=0.1, task_jitter=(0.05, math.pi / 8), ground_effect=True,
                      rotor_drag=True, motor_tau=C.CF_MOTOR_TAU),
        ppo=PPOConfig(num_timesteps=50_000_000, discounting=0.99, batch_size=256,
                      num_updates_per_batch=8, learning_rate=1e-3, entropy_cost=3e-3,
                      initial_action_std=0.8, initial_action_mean=(0.0, 0.0, -0.5)),
        target_success=0.95, target_margin=0.0, eval_episodes_per_row=1,
    )


def _robust() -> TrainConfig:
    # Every randomisation of task/randomize.py on, over the ranges a deployed policy
    # should survive. PPO settings: the default preset's, untuned for this harder task.
    # The start radius reaches 5 m (plus the 0.2 m deviation per axis, up to 5.35 m), so
    # the boundary moves from 5 to 6 m: no episode may start out of bounds. The task box
    # replaces the 9 tasks and their jitter. The air's three effects (the default's) have
    # their coefficients scaled per episode (the motor's time constant up to 0.02 s). A
    # quarter of the episodes start from the paper's pose, where the suite judges most of its
    # conditions: from the ranges alone, policies of 105-200 M steps failed there (73-88 % on
    # the worst nominal task) while their wide starts landed 99.7-99.8 % (docs/robustness.md).
    default = _default()
    env = dataclasses.replace(
        default.env,
        start_radius=(1.5, 5.0), start_elevation=(0.15, 1.2), start_azimuth=(0.0, 2 * math.pi),
        paper_start_prob=0.25, boundary=6.0, task_jitter=(0.0, 0.0), action_delay=(0, 2),
        obs_noise_pos=(0.0, 0.05), obs_noise_vel=(0.0, 0.05), mass_scale=(0.8, 1.2),
        thrust_scale=(0.9, 1.1), wheel_friction=(0.5, 1.0), task_box=C.TASK_BOX,
        command_change_prob=0.5, ground_effect_scale=(0.5, 1.5), drag_scale=(0.5, 2.0),
        motor_tau_scale=(0.5, 4.0),
    )
    # Judged under the conditions it trains for, to the robust suite's bar of 90 %, at the
    # margin its runs were measured with (TrainConfig's, not the default preset's 0).
    return dataclasses.replace(default, env=env, eval_conditions="training",
                               target_success=0.9, target_margin=TrainConfig.target_margin)


PRESETS = {
    "default": _default(),
    "paper": _paper(),
    "smoke": _smoke(),
    "robust": _robust(),
}
"""Named starting points of ``train.py --preset``: ``default`` (a GPU from scratch),
``paper`` (the paper's PPO settings), ``smoke`` (a CPU check in under a minute) and ``robust``
(every randomisation on; the default's PPO settings, untuned for it). Only
``robust`` randomises anything beyond the default's task jitter; ``default`` and ``robust``
simulate the air near the deck (``paper`` and ``smoke`` do not)."""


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
