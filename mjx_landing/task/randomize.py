"""Per-episode domain randomisation: one declaration per randomisation, from which the
episode's ``Domain``, its ``draw`` and the episode's model edits are built.

In the manner of MuJoCo Playground's ``randomize.py``: pure functions of a config and a
key, no state. ``draw`` turns the config's ranges and one key into a ``Domain``, the
handful of numbers that make one episode what it is; ``LandingEnv`` keeps it in
``state.info["domain"]`` from reset to the episode's end, and applies it:

| randomisation   | EnvConfig field(s)             | where it acts                                     |
|-----------------|--------------------------------|---------------------------------------------------|
| start pose      | start_*, paper_start_prob      | ``start_position`` at reset                       |
| action latency  | action_delay                   | the delay line (``push``/``delayed``) in step      |
| sensor noise    | obs_noise_pos, obs_noise_vel   | ``observe``: the policy's observation only         |
| drone mass      | mass_scale                     | the episode's model: body mass and inertia        |
| rotor thrust    | thrust_scale                   | the episode's model: the rotor actuators' gain    |
| tyre friction   | wheel_friction                 | the episode's model: the tyre-floor contact pairs |
| task box        | task_box                       | ``box_task`` at reset (env and training wrappers)  |
| command change  | command_change_prob, _steps    | step: ``info["task"]`` switches at ``change_step`` |
| ground effect   | ground_effect_scale            | the episode's air: the ground-effect coefficient  |
| rotor drag      | drag_scale                     | the episode's air: both drag coefficients         |
| motor lag       | motor_tau_scale                | the episode's air: the rotors' time constant      |

Each row is a ``Randomisation`` in ``DECLARATIONS``: the config fields that switch it
on, the key streams it draws from (a number per stream, stated with it: adding a
randomisation changes no other draw), its draw, its model edit if it has one, and the
suite conditions that test it (``evaluation.suite``). The air's three effects
(``ground_effect``, ``rotor_drag``, ``motor_tau``) are physics, not randomisations: ``nominal``
keeps them; their declarations draw the coefficients the step uses (``episode_air``), zero
where the episode's config has the effect off, so that one program that traces an effect
also runs episodes without it.

The PID and the drive keep their nominal models (mass, kf): the policy, not the
controller, has to cope. Everything is deterministic given the key and works under
``jit``/``vmap``/``pmap`` with no host callback. Which randomisations exist in the traced
program is static (a field that is None is never traced); their values are data, so one
compiled program serves every draw, and a ``Domain`` handed in from outside
(``eval.py --suite``: each condition draws from its own config) runs in the same
program. Neutral values (delay 0, noise 0, scales 1, the model's friction, no command
change) reproduce the unrandomised episode exactly.
"""

import dataclasses
import math
import zlib
from typing import Callable

import jax
import jax.numpy as jnp

from mjx_landing import constants as C
from mjx_landing.sim import aero
from mjx_landing.task.config import EnvConfig
from mjx_landing.task.domain import Domain

NEVER = 2**31 - 1  # change_step of an episode without a command change


@dataclasses.dataclass(frozen=True)
class Randomisation:
    """One randomisation: everything the package needs to know about it."""

    name: str
    switches: tuple[str, ...]  # EnvConfig fields that switch it on (None, or 0: off); (): always drawn
    fields: tuple[str, ...]  # the Domain fields its draw yields
    draw: Callable | None  # (config, keys, context) -> {field: array}; keys(stream) a key
    streams: dict | None = None  # stream name -> fold_in number; None: {name: crc32 of the name}
    edit_model: Callable | None = None  # (mjx model, domain, scene ids) -> the episode's model
    edit_air: Callable | None = None  # (aero.Aero, domain) -> the episode's coefficients of the air
    traces: tuple[str, ...] = ()  # EnvConfig fields of the physics it acts on (kept by nominal)
    conditions: tuple = ()  # (name, description, EnvConfig overrides): suite rows that test it

    def stream_numbers(self) -> dict:
        return self.streams if self.streams is not None else {self.name: zlib.crc32(self.name.encode())}

    def on(self, config) -> bool:
        return any(getattr(config, n) not in (None, 0, 0.0) for n in self.switches)


def uniform(key, value_range, neutral):
    """A uniform draw from ``value_range`` (low, high); ``neutral`` where it is None."""
    if value_range is None:
        return jnp.asarray(neutral, jnp.float32)
    return jax.random.uniform(key, (), minval=value_range[0], maxval=value_range[1])


def scale(field: str, neutral=1.0):
    """The draw of a scalar range ``field`` (uniform; ``neutral`` where it is None)."""
    return lambda c, keys, ctx: {field: uniform(keys(field), getattr(c, field), neutral)}


def box_task(key: jax.Array, box) -> jax.Array:
    """(v, w) (2,) uniform in ``box`` ((v_low, v_high), (w_low, w_high))."""
    low = jnp.asarray([box[0][0], box[1][0]], jnp.float32)
    high = jnp.asarray([box[0][1], box[1][1]], jnp.float32)
    return jax.random.uniform(key, (2,), minval=low, maxval=high)


def _start_pose(c, keys, ctx):
    low = jnp.asarray([c.start_radius[0], c.start_elevation[0], c.start_azimuth[0]], jnp.float32)
    high = jnp.asarray([c.start_radius[1], c.start_elevation[1], c.start_azimuth[1]], jnp.float32)
    pose = jax.random.uniform(keys("start_pose"), (3,), minval=low, maxval=high)  # (3,)
    if c.paper_start_prob > 0:
        paper = jax.random.bernoulli(keys("paper_start"), c.paper_start_prob)
        pose = jnp.where(paper, jnp.asarray(C.PAPER_START_POSE, jnp.float32), pose)
    return {"start_pose": pose}


def _action_delay(c, keys, ctx):
    delay = jnp.zeros((), jnp.int32)
    if c.action_delay is not None:
        delay = jax.random.randint(keys("action_delay"), (), c.action_delay[0], c.action_delay[1] + 1)
    return {"action_delay": delay.astype(jnp.int32)}


def _obs_noise(c, keys, ctx):
    return {"obs_noise": jnp.stack([uniform(keys("obs_noise_pos"), c.obs_noise_pos, 0.0),
                                    uniform(keys("obs_noise_vel"), c.obs_noise_vel, 0.0)])}  # (2,)


def _command_change(c, keys, ctx):
    task = ctx["task"]
    change_step, change_task = jnp.asarray(NEVER, jnp.int32), task
    if c.command_change_prob > 0:
        on = jax.random.bernoulli(keys("change_on"), c.command_change_prob)
        lo, hi = c.command_change_steps
        change_step = jnp.where(on, jax.random.randint(keys("change_step"), (), lo, hi + 1), NEVER)
        if c.task_box is not None:
            change_task = box_task(keys("change_task"), c.task_box)
        else:  # another of the listed tasks: the next one if the draw hits the current
            tasks = jnp.asarray(c.tasks, jnp.float32)  # (T, 2)
            i = jax.random.randint(keys("change_task"), (), 0, tasks.shape[0])
            i = jnp.where(jnp.all(tasks[i] == task), (i + 1) % tasks.shape[0], i)
            change_task = tasks[i]
    return {"change_step": change_step.astype(jnp.int32), "change_task": change_task}


def _air_scale(effect: str, field: str):
    """The draw of an effect's per-episode factor: uniform in ``field``'s range (1 where it
    is None) when the config has ``effect`` on, else 0 (no effect in a program tracing it)."""
    def draw(c, keys, ctx):
        on = getattr(c, effect) not in (None, False)
        value = uniform(keys(field), getattr(c, field), 1.0) if on else jnp.zeros((), jnp.float32)
        return {field: value}
    return draw


def _motor_tau(c, keys, ctx):
    """The episode's time constant, s: motor_tau x its factor; 0 (instant) when off."""
    factor = _air_scale("motor_tau", "motor_tau_scale")(c, keys, ctx)["motor_tau_scale"]
    return {"motor_tau": factor * (c.motor_tau or 0.0)}


def _scale_mass(model, domain, ids):
    b, s = ids.drone_body, domain.mass_scale
    return model.replace(body_mass=model.body_mass.at[b].multiply(s),
                         body_inertia=model.body_inertia.at[b].multiply(s))


def _scale_thrust(model, domain, ids):
    """Force = gain x control, after the control's clip: the thrust at full throttle scales too."""
    rotors = jnp.asarray(ids.rotor_actuators)
    return model.replace(actuator_gainprm=model.actuator_gainprm.at[rotors, 0].multiply(domain.thrust_scale))


def _set_friction(model, domain, ids):
    """condim 3: the two tangential coefficients."""
    pairs = jnp.asarray(ids.wheel_pairs)
    return model.replace(pair_friction=model.pair_friction.at[pairs, :2].set(domain.wheel_friction))


DECLARATIONS = [
    Randomisation("start_pose", ("paper_start_prob",), ("start_pose",), _start_pose,
                  {"start_pose": 0, "paper_start": 11}, conditions=(
        ("wide-start", "start radius 1.5-5 m, any azimuth, elevation 0.15-1.2 rad",
         {"start_radius": (1.5, 5.0), "start_elevation": (0.15, 1.2), "start_azimuth": (0.0, 2 * math.pi)}),)),
    Randomisation("action_delay", ("action_delay",), ("action_delay",), _action_delay, {"action_delay": 1},
                  conditions=(("delay-1", "actions arrive 1 policy step (0.2 s) late", {"action_delay": (1, 1)}),
                              ("delay-2", "actions arrive 2 policy steps (0.4 s) late", {"action_delay": (2, 2)}))),
    Randomisation("obs_noise", ("obs_noise_pos", "obs_noise_vel"), ("obs_noise",), _obs_noise,
                  {"obs_noise_pos": 2, "obs_noise_vel": 3}, conditions=(
                      ("noise-0.05", "Gaussian noise, sigma 0.05 m and 0.05 m/s, on the relative position and "
                       "velocity", {"obs_noise_pos": (0.05, 0.05), "obs_noise_vel": (0.05, 0.05)}),)),
    Randomisation("mass_scale", ("mass_scale",), ("mass_scale",), scale("mass_scale"), {"mass_scale": 4},
                  _scale_mass, conditions=(("mass-0.8", "drone mass and inertia x 0.8", {"mass_scale": (0.8, 0.8)}),
                                           ("mass-1.2", "drone mass and inertia x 1.2", {"mass_scale": (1.2, 1.2)}))),
    Randomisation("thrust_scale", ("thrust_scale",), ("thrust_scale",), scale("thrust_scale"),
                  {"thrust_scale": 5}, _scale_thrust, conditions=(
                      ("thrust-0.9", "rotor thrust coefficient x 0.9", {"thrust_scale": (0.9, 0.9)}),
                      ("thrust-1.1", "rotor thrust coefficient x 1.1", {"thrust_scale": (1.1, 1.1)}))),
    Randomisation("wheel_friction", ("wheel_friction",), ("wheel_friction",),
                  lambda c, keys, ctx: {"wheel_friction": uniform(keys("wheel_friction"), c.wheel_friction,
                                                                   ctx["wheel_friction0"])},
                  {"wheel_friction": 6}, _set_friction, conditions=(
                      ("friction-0.5", "tyre-floor friction 0.5 (nominal 0.8)", {"wheel_friction": (0.5, 0.5)}),)),
    Randomisation("task_box", ("task_box",), (), None, {}),  # acts at reset: box_task
    Randomisation("command_change", ("command_change_prob",), ("change_step", "change_task"), _command_change,
                  {"change_on": 7, "change_step": 8, "change_task": 9}, conditions=(
                      ("command-change", "one command change per episode, 1-8 s in, to a task drawn from "
                       "v 0-0.4 m/s, w -1..1 rad/s", {"command_change_prob": 1.0, "task_box": C.TASK_BOX}),)),
    Randomisation("noise_key", (), ("noise_key",), lambda c, keys, ctx: {"noise_key": keys("noise")},
                  {"noise": 10}),  # the observation noise's key (folded with the step)
    Randomisation("ground_effect_scale", ("ground_effect_scale",), ("ground_effect_scale",),
                  _air_scale("ground_effect", "ground_effect_scale"),
                  edit_air=lambda air, d: air.replace(ground_effect=air.ground_effect * d.ground_effect_scale),
                  traces=("ground_effect",), conditions=(
                      ("ground-effect-1.5", "ground effect over the floor and the deck, 1.5 x the cf2x "
                       "coefficient", {"ground_effect": True, "ground_effect_scale": (1.5, 1.5)}),)),
    Randomisation("drag_scale", ("drag_scale",), ("drag_scale",), _air_scale("rotor_drag", "drag_scale"),
                  edit_air=lambda air, d: air.replace(drag_xy=air.drag_xy * d.drag_scale,
                                                      drag_z=air.drag_z * d.drag_scale),
                  traces=("rotor_drag",), conditions=(
                      ("drag-2", "rotor drag, twice the cf2x coefficients", {"rotor_drag": True,
                                                                             "drag_scale": (2.0, 2.0)}),)),
    Randomisation("motor_tau_scale", ("motor_tau_scale",), ("motor_tau",), _motor_tau,
                  edit_air=lambda air, d: air.replace(motor_tau=d.motor_tau),
                  traces=("motor_tau",), conditions=(
                      ("motor-lag-0.02", "rotors follow their command with a 0.02 s time constant",
                       {"motor_tau": 4 * C.CF_MOTOR_TAU}),)),
]
"""Every randomisation, in the order of the Domain's fields and the suite's rows."""


def register(declaration: Randomisation) -> None:
    """Adds ``declaration`` to ``DECLARATIONS`` (an extension outside the package; a test's)."""
    if any(d.name == declaration.name for d in DECLARATIONS):
        raise ValueError(f"a randomisation named {declaration.name!r} exists")
    DECLARATIONS.append(declaration)


def traced_physics() -> tuple[str, ...]:
    """EnvConfig fields of the physics the declarations act on (``Randomisation.traces``)."""
    return tuple(n for d in DECLARATIONS for n in d.traces)


def switches() -> tuple[str, ...]:
    """EnvConfig fields that switch a randomisation on (None, or 0 for the probability: off)."""
    return tuple(n for d in DECLARATIONS for n in d.switches)


def active(config) -> tuple[str, ...]:
    """The switch fields ``config`` has on."""
    return tuple(n for n in switches() if getattr(config, n) not in (None, 0, 0.0))


def draw(config, key: jax.Array, task: jax.Array, wheel_friction0: float) -> Domain:
    """One episode's ``Domain`` from ``config``'s ranges; ``task`` (2,) is the episode's
    first task (a command change picks another), ``wheel_friction0`` the model's own
    tyre friction (what an off ``wheel_friction`` keeps).

    Each stream has its own key (``fold_in(key, number)``, the number declared with it),
    so switching one randomisation on, or declaring a new one, leaves every other draw as
    it was: conditions of an evaluation differ in one thing.
    """
    numbers = {n: i for d in DECLARATIONS for n, i in d.stream_numbers().items()}
    keys = lambda stream: jax.random.fold_in(key, numbers[stream])
    context = {"task": jnp.asarray(task, jnp.float32), "wheel_friction0": wheel_friction0}
    values = {}
    for d in DECLARATIONS:
        if d.draw is not None:
            values.update(d.draw(config, keys, context))
    return Domain(**values)


def nominal(config: EnvConfig) -> EnvConfig:
    """``config`` with every randomisation off, no task jitter, and a fixed start pose: its
    own if it has one (a start range of no width is part of the task, not a
    randomisation), else the paper's: the conditions ``eval.py`` and the trainer's
    evaluation judge a policy in unless asked otherwise."""
    off = type(config)()  # a subclass with more randomisations: its own defaults
    names = switches() + ("command_change_steps", "task_jitter")
    pose = ("start_radius", "start_elevation", "start_azimuth")
    if any(getattr(config, n)[0] != getattr(config, n)[1] for n in pose):
        names += pose
    return dataclasses.replace(config, **{n: getattr(off, n) for n in names})


def union(configs) -> EnvConfig:
    """The first of ``configs`` with every randomisation any of them has switched on (the
    widest delay line): an env whose one compiled program runs episodes drawn from any of
    them (``LandingEnv.draw_domain(..., config=...)``), the air's effects that any has on
    among them. Fields other than the randomisations and those effects must agree."""
    first, *rest = configs
    on_fields = switches() + traced_physics()
    for other in rest:
        differ = [f.name for f in dataclasses.fields(EnvConfig) if f.name not in on_fields
                  and f.name not in ("start_radius", "start_elevation", "start_azimuth",
                                     "command_change_steps")
                  and getattr(other, f.name) != getattr(first, f.name)]
        if differ:
            raise ValueError(f"configs differ beyond their randomisation: {', '.join(differ)}")
    out = {}
    for name in on_fields:
        on = [getattr(c, name) for c in configs if getattr(c, name) not in (None, False, 0, 0.0)]
        if on:
            out[name] = on[0]
    delays = [c.action_delay for c in configs if c.action_delay is not None]
    if delays:
        out["action_delay"] = (0, max(d[1] for d in delays))
    return dataclasses.replace(first, **out)


def episode_model(model, domain: Domain, ids, config):
    """The MJX model of one episode: ``model`` with each model edit of the randomisations
    ``config`` switches on (``Randomisation.edit_model``). ``ids``: ``scene.SceneIds``.

    Quantities MuJoCo derives from the mass at compile time stay nominal: the drone's
    ``body_invweight0`` (it only softens the feet's contacts a little) and the subtree
    masses (read by sensors this scene lacks).
    """
    for d in DECLARATIONS:
        if d.edit_model is not None and d.on(config):
            model = d.edit_model(model, domain, ids)
    return model


def episode_air(domain: Domain) -> aero.Aero:
    """The coefficients of the air for one episode: the nominal cf2x ones with each
    declaration's ``edit_air`` (a zero factor where the episode has the effect off)."""
    air = aero.nominal_aero()
    for d in DECLARATIONS:
        if d.edit_air is not None:
            air = d.edit_air(air, domain)
    return air


def changes_model(config) -> bool:
    """Whether ``episode_model`` changes anything for ``config`` (else: the model as is)."""
    return any(d.edit_model is not None and d.on(config) for d in DECLARATIONS)


# --- Where it acts -----------------------------------------------------------------------------
def direction(elevation, azimuth) -> jax.Array:
    """Unit vector (3,) at ``elevation`` above the horizontal and ``azimuth`` from +x."""
    return jnp.stack([jnp.cos(elevation) * jnp.cos(azimuth), jnp.cos(elevation) * jnp.sin(azimuth),
                      jnp.sin(elevation)])


def start_point(centre, pose) -> jax.Array:
    """``centre`` (3,) + radius along (elevation, azimuth), for ``pose`` (3,) (radius m,
    elevation rad, azimuth rad): the start before its deviation."""
    return centre + pose[0] * direction(pose[1], pose[2])


def start_position(key: jax.Array, centre: jax.Array, pose: jax.Array, deviation: float,
                   fixed=None) -> jax.Array:
    """The drone's start (3,): ``start_point(centre, pose)`` plus a uniform deviation of
    +-``deviation`` m per axis drawn from ``key``.

    ``fixed``: (pose0 (3,), point0 (3,)), a pose and its start point computed beforehand
    (outside jit), taken as they are when ``pose`` equals pose0. Inside a compiled program
    XLA fuses the multiply-add and rounds it once, an ulp away from the precomputed point
    (1.2e-7 m): enough for a random-action episode to drift apart within seconds, so the
    paper's fixed start stays the very number it always was.
    """
    point = start_point(centre, pose)
    if fixed is not None:
        pose0, point0 = fixed
        point = jnp.where(jnp.all(pose == pose0), point0, point)
    return point + jax.random.uniform(key, (3,), minval=-deviation, maxval=deviation)


def push(buffer: jax.Array, action: jax.Array) -> jax.Array:
    """The delay line (K_max + 1, A) after the policy output ``action`` (A,): the last row
    is the newest; it starts as zeros (hold position)."""
    return jnp.concatenate([buffer[1:], action[None]])


def delayed(buffer: jax.Array, delay: jax.Array) -> jax.Array:
    """The action (A,) output ``delay`` (<= K_max, may be traced) steps before the newest
    one in ``buffer`` -- zeros before there was one."""
    return buffer[buffer.shape[0] - 1 - delay]


def observe(obs: jax.Array, domain: Domain, step: jax.Array) -> jax.Array:
    """The policy's view of the true observation ``obs`` (8,) at policy ``step``: Gaussian
    noise of the episode's sigmas on the relative position and velocity, drawn from
    (episode, step); the task command stays exact."""
    z = jax.random.normal(jax.random.fold_in(domain.noise_key, step), (6,))
    return obs.at[C.RELATIVE].add(jnp.repeat(domain.obs_noise, 3) * z)
