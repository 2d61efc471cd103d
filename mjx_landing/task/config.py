"""The landing task's configuration: ``EnvConfig`` (a docstring per field), its JSON form
and the checks of its ranges.

Pure Python (no JAX), so a command line checks it before JAX is imported.
"""

import dataclasses
import math

from mjx_landing import constants as C


TaskList = tuple[tuple[float, float], ...]
"""(speed m/s, turn rate rad/s) of each task; cli/parse.py reads it from the command line."""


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
    start_radius: tuple[float, float] = (C.PAPER_START_POSE[0],) * 2
    """(low, high) start distance from the landing-area centre, m, drawn uniformly per
    episode; (3, 3): the paper's fixed 3 m. A single number x means (x, x)."""
    start_elevation: tuple[float, float] = (C.PAPER_START_POSE[1],) * 2
    """(low, high) start elevation angle above the horizontal, rad, uniform per episode;
    the paper: pi/8."""
    start_azimuth: tuple[float, float] = (C.PAPER_START_POSE[2],) * 2
    """(low, high) start azimuth from +x, rad, uniform per episode; the paper: pi/2 (on the
    UGV's left, +y); (0, 2 pi): any direction."""
    start_deviation: float = 0.2
    """Half-width of the uniform random deviation added to each start coordinate, m (after
    the radius, elevation and azimuth)."""
    paper_start_prob: float = 0.0
    """Probability that an episode starts from the paper's pose (3 m, pi/8, pi/2, then the
    deviation) instead of a draw from the start ranges: wide ranges give that one pose,
    where ``eval.py`` and most of the robust suite judge a policy, little weight. 0: never."""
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
    tasks: TaskList = C.TRAINING_TASKS
    """(speed m/s, turn rate rad/s) of each training task, balanced across environments;
    written as eval.py's --tasks: "0.1,0;0.2,0.5"."""
    task_jitter: tuple[float, float] = (0.0, 0.0)
    """Half-widths (m/s, rad/s) of a uniform perturbation of each training environment's
    task, drawn once per environment and kept (the UGV drives it, the policy observes it);
    (0, 0): the paper's exact tasks. Training only: evaluation uses the exact tasks."""

    # --- The air near the deck (sim/aero.py): physics the paper's simulator lacks. ---------
    # Off here (the paper's thrust = kf rpm^2 and instant motors; an effect that is off is
    # not traced), on in the default and robust presets; a policy trained with one on is
    # evaluated with it on.
    ground_effect: bool = False
    """Ground effect over the floor and the UGV's deck: each rotor's thrust grows as
    gym-pybullet-drones' ``_groundEffect`` computes it (cf2x coefficient 11.36859), with the
    rotor's height above the surface below it."""
    rotor_drag: bool = False
    """Rotor drag: a force against the drone's velocity, proportional to the summed rotor
    speeds (gym-pybullet-drones' ``_drag``, cf2x coefficients), in the body frame."""
    motor_tau: float | None = None
    """First-order time constant of the rotors' response to a commanded speed, s
    (Crazyflie 2.x: 0.005, ``constants.CF_MOTOR_TAU``). None: the rotors follow at once."""

    # --- Per-episode randomisation (task/randomize.py), drawn on every reset. -------------
    # None (the default and every preset but "robust"): off, the code path is not even
    # traced, so the episode is the unrandomised one exactly; a (low, high) range of zero
    # width at the nominal value gives the same episode through the randomised path (tested).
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
    ground_effect_scale: tuple[float, float] | None = None
    """(low, high) factor on the ground-effect coefficient, uniform per episode (needs
    ground_effect). None: the cf2x coefficient."""
    drag_scale: tuple[float, float] | None = None
    """(low, high) factor on both rotor-drag coefficients, uniform per episode (needs
    rotor_drag). None: the cf2x coefficients."""
    motor_tau_scale: tuple[float, float] | None = None
    """(low, high) factor on motor_tau, uniform per episode (needs motor_tau). None:
    motor_tau itself."""

    def __post_init__(self):
        for name in ("start_radius", "start_elevation", "start_azimuth"):  # x -> (x, x)
            value = getattr(self, name)
            if isinstance(value, (int, float)):
                object.__setattr__(self, name, (float(value), float(value)))


def tuples_from_json(value):
    """JSON lists (nested) back to the tuples they were written from."""
    return tuple(tuples_from_json(v) for v in value) if isinstance(value, list) else value


def env_kwargs_from_json(values: dict) -> dict:
    """``EnvConfig`` keyword arguments from their JSON form: its lists back to tuples.

    A config written before a field existed simply lacks it (the field's default, off for
    every randomisation); the start pose's old single numbers become (x, x) ranges."""
    env = {k: tuples_from_json(v) for k, v in values.items()}
    for name in ("start_radius", "start_elevation", "start_azimuth"):
        if isinstance(env.get(name), (int, float)):
            env[name] = (float(env[name]), float(env[name]))
    return env


PAPER_DISCOUNT = 0.9
"""The paper's gamma: the shaping discount of an environment no PPO trains with."""


def shaping_discount_of(env: EnvConfig, ppo_discount: float = PAPER_DISCOUNT) -> EnvConfig:
    """``env`` with a concrete shaping discount: its own, or where None the discount of the
    PPO that trains with it (potential-based shaping leaves the optimal policy alone only
    with PPO's own gamma), the paper's 0.9 where none does (evaluation)."""
    if env.shaping_discount is not None:
        return env
    return dataclasses.replace(env, shaping_discount=ppo_discount)


def physics_steps_per_env_step(env: EnvConfig) -> int:
    """Physics steps in one policy step of ``env`` (whose timesteps validation has checked)."""
    from mjx_landing.sim.plant import substeps  # brings MJX: not at import (command lines read this first)

    return env.control_steps * substeps(env.control_dt, env.physics_dt)


MAX_TURN_RATE = 2 * C.HUSKY_MAX_SPEED / C.HUSKY_TRACK
"""Turn rate, rad/s, at which the UGV's wheels of one side reach its top speed (~3.6)."""


def check_task(v, w, flag: str = "--tasks") -> None:
    """ValueError unless (v m/s, w rad/s) is finite and within the UGV's reach: |v| up to
    ``HUSKY_MAX_SPEED``, |w| up to ``MAX_TURN_RATE``."""
    if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in (v, w)):
        raise ValueError(f"{flag}: task ({v}, {w}) is not finite")
    if abs(v) > C.HUSKY_MAX_SPEED or abs(w) > MAX_TURN_RATE:
        raise ValueError(f"{flag}: task ({v:g} m/s, {w:g} rad/s) is beyond the UGV: speed within "
                         f"+-{C.HUSKY_MAX_SPEED:g} m/s, turn rate within +-{MAX_TURN_RATE:.2f} rad/s")


TASKS_SYNTAX = '"speed,turn_rate;..." (m/s, rad/s), or the numbers alone: "v w v w"'
"""How train.py's and eval.py's --tasks are written (``tasks_from_text``)."""


def tasks_from_text(text: str) -> TaskList:
    """Tasks as both command lines take them: "v,w;v,w" (';' or spaces between tasks) or
    the numbers alone, "v w v w". ValueError names the item that is not two numbers;
    ranges are ``check_task``'s."""
    if "," in text:
        items = text.replace(";", " ").split()
    else:
        numbers = text.replace(";", " ").split()
        items = [" ".join(numbers[i:i + 2]) for i in range(0, len(numbers), 2)]
    tasks = []
    for item in items:
        try:
            v, w = (float(x) for x in item.replace(",", " ").split())
        except ValueError:
            raise ValueError(f"malformed task {item!r} in --tasks: expected {TASKS_SYNTAX}") from None
        tasks.append((v, w))
    return tuple(tasks)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _check_range(name, value, low=-math.inf, integer=False, positive=False):
    """ValueError unless ``value`` is None or a (low, high) pair of finite numbers."""
    if value is None:
        return
    text = " ".join(map(str, value))
    if (len(value) != 2 or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in value)
            or (integer and not all(float(x).is_integer() for x in value))):
        kind = "integers" if integer else "numbers"
        raise ValueError(f"{_flag(name)} must be two {kind} LOW HIGH, got {text}")
    if value[0] > value[1]:
        raise ValueError(f"{_flag(name)} {text}: the range's low end is above its high end")
    if value[0] < low or (positive and value[0] <= 0):
        bound = "positive" if positive else f">= {low:g}"
        raise ValueError(f"{_flag(name)} {text}: must be {bound}")


def _number(name, value, low=-math.inf, high=math.inf, positive=False, optional=False):
    """ValueError unless ``value`` is a finite number in [low, high] (> 0 with ``positive``)."""
    if value is None and optional:
        return
    ok = isinstance(value, (int, float)) and math.isfinite(value) and low <= value <= high
    if not ok or (positive and value <= 0):
        bound = "a positive number" if positive else f"a number in [{low:g}, {high:g}]"
        raise ValueError(f"{_flag(name)} must be {bound}, got {value}")


MAX_STEPS = 10**9
"""Largest episode length or per-step count accepted (integers are bounded, never overflow)."""


def _check_scalars(c: EnvConfig) -> None:
    for name in ("episode_length", "control_steps", "landing_steps"):
        value = getattr(c, name)
        if not (isinstance(value, int) and value >= 1):
            raise ValueError(f"{_flag(name)} must be positive, got {value}")
        if value > MAX_STEPS:
            raise ValueError(f"{_flag(name)} must be at most {MAX_STEPS:,}, got {value}")
    for name in ("physics_dt", "control_dt", "action_limit", "boundary", "r_dock"):
        _number(name, getattr(c, name), positive=True)
    steps = round(c.control_dt / c.physics_dt)
    if steps < 1 or abs(steps * c.physics_dt - c.control_dt) > 1e-9:
        raise ValueError(f"--physics-dt {c.physics_dt} must divide --control-dt {c.control_dt} into whole steps")
    _number("reward_k", c.reward_k, low=0)
    _number("shaping_k", c.shaping_k, low=0, optional=True)
    _number("shaping_discount", c.shaping_discount, low=0, high=1, optional=True)
    _number("start_deviation", c.start_deviation, low=0)
    for name in ("command_change_prob", "paper_start_prob"):
        value = getattr(c, name)
        if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
            raise ValueError(f"{_flag(name)} must lie within [0, 1], got {value}")


def _check_tasks(c: EnvConfig) -> None:
    if not c.tasks:
        raise ValueError('--tasks holds no task: give speed and turn rate pairs, e.g. --tasks "0.1,0;0.2,0.5"')
    for task in c.tasks:
        if len(task) != 2:
            raise ValueError(f"--tasks must be speed and turn rate pairs, got {task}")
        check_task(*task)
    if not (len(c.task_jitter) == 2 and all(isinstance(x, (int, float)) and math.isfinite(x) and x >= 0
                                            for x in c.task_jitter)):
        raise ValueError(f"--task-jitter must be two numbers >= 0 (m/s, rad/s), got "
                         f"{' '.join(map(str, c.task_jitter))}")
    if c.task_box is not None:
        if len(c.task_box) != 2:
            raise ValueError("--task-box must be V_LOW V_HIGH W_LOW W_HIGH (m/s, rad/s)")
        _check_range("task_box", c.task_box[0])
        _check_range("task_box", c.task_box[1])
        for v in c.task_box[0]:
            for w in c.task_box[1]:
                check_task(v, w, "--task-box")
        if any(c.task_jitter):
            raise ValueError("--task-box and --task-jitter exclude each other: the box replaces "
                             "the tasks and their jitter")


def check_ranges(config: EnvConfig) -> None:
    """Raises ValueError (one line, naming the flag) for any setting of ``config`` an
    episode cannot run with: non-finite or out-of-range numbers, tasks beyond the UGV,
    ranges ``randomize.draw`` cannot draw from. Pure Python: the command lines of train
    and eval check it before JAX is imported."""
    c = config
    _check_scalars(c)
    _check_tasks(c)
    _check_range("start_radius", c.start_radius, positive=True)
    _check_range("start_elevation", c.start_elevation, low=-math.pi / 2)
    if c.start_elevation[1] > math.pi / 2:
        raise ValueError("--start-elevation must lie within [-pi/2, pi/2] rad")
    _check_range("start_azimuth", c.start_azimuth)
    _check_range("action_delay", c.action_delay, low=0, integer=True)
    _check_range("obs_noise_pos", c.obs_noise_pos, low=0)
    _check_range("obs_noise_vel", c.obs_noise_vel, low=0)
    _check_range("mass_scale", c.mass_scale, positive=True)
    _check_range("thrust_scale", c.thrust_scale, positive=True)
    _check_range("wheel_friction", c.wheel_friction, positive=True)
    _check_range("command_change_steps", c.command_change_steps, low=0, integer=True)
    _check_air(c)


def _check_air(c: EnvConfig) -> None:
    for name in ("ground_effect", "rotor_drag"):
        if not isinstance(getattr(c, name), bool):
            raise ValueError(f"{_flag(name)} must be true or false, got {getattr(c, name)}")
    _number("motor_tau", c.motor_tau, positive=True, optional=True)
    for scale, effect in (("ground_effect_scale", "ground_effect"), ("drag_scale", "rotor_drag"),
                          ("motor_tau_scale", "motor_tau")):
        _check_range(scale, getattr(c, scale), positive=True)
        if getattr(c, scale) is not None and getattr(c, effect) in (None, False):
            raise ValueError(f"{_flag(scale)} scales an effect that is off: give {_flag(effect)} too")
