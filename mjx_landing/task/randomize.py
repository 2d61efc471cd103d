"""Per-episode domain randomisation: what ``EnvConfig``'s ranges draw, and where it acts.

In the manner of MuJoCo Playground's ``randomize.py``: pure functions of a config and a
key, no state. ``draw`` turns the config's ranges and one key into a ``Domain``, the
handful of numbers that make one episode what it is; ``LandingEnv`` keeps it in
``state.info["domain"]`` from reset to the episode's end, and applies it:

| randomisation   | EnvConfig field(s)             | where it acts                                     |
|-----------------|--------------------------------|---------------------------------------------------|
| start pose      | start_radius/elevation/azimuth | ``start_position`` at reset                       |
| action latency  | action_delay                   | the delay line (``push``/``delayed``) in step      |
| sensor noise    | obs_noise_pos, obs_noise_vel   | ``observe``: the policy's observation only         |
| drone mass      | mass_scale                     | ``episode_model``: body mass and inertia           |
| rotor thrust    | thrust_scale                   | ``episode_model``: the rotor actuators' gain       |
| tyre friction   | wheel_friction                 | ``episode_model``: the tyre-floor contact pairs    |
| task box        | task_box                       | ``box_task`` at reset (env and training wrappers)  |
| command change  | command_change_prob, _steps    | step: ``info["task"]`` switches at ``change_step`` |

The PID and the drive keep their nominal models (mass, kf): the policy, not the
controller, has to cope. Everything is deterministic given the key and works under
``jit``/``vmap``/``pmap`` with no host callback. Which randomisations exist in the traced
program is static (a field that is None is never traced: today's episode bit for bit);
their values are data, so one compiled program serves every draw, and a ``Domain`` handed
in from outside (``eval.py --suite``: each condition draws from its own config) runs in
the same program. Neutral values (delay 0, noise 0, scales 1, the model's friction, no
command change) reproduce the unrandomised episode exactly.
"""

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from mjx_landing.task.config import EnvConfig

NEVER = 2**31 - 1  # change_step of an episode without a command change
# One key stream per drawn quantity (fold_in(key, i)), whatever else is on.
_STREAMS = ("start_pose", "action_delay", "obs_noise_pos", "obs_noise_vel", "mass_scale",
            "thrust_scale", "wheel_friction", "change_on", "change_step", "change_task", "noise")

RANDOMISATIONS = ("action_delay", "obs_noise_pos", "obs_noise_vel", "mass_scale", "thrust_scale",
                  "wheel_friction", "task_box", "command_change_prob")
"""EnvConfig fields that switch a randomisation on (None, or 0 for the probability: off)."""


@struct.dataclass
class Domain:
    """One episode's draw; batched environments carry a leading batch axis on each field."""

    start_pose: jax.Array  # (3,) radius m, elevation rad, azimuth rad
    action_delay: jax.Array  # () int32, policy steps
    obs_noise: jax.Array  # (2,) sigma of the relative position (m) and velocity (m/s) noise
    mass_scale: jax.Array  # () factor on the drone's mass and inertia
    thrust_scale: jax.Array  # () factor on the rotors' thrust coefficient
    wheel_friction: jax.Array  # () sliding friction of the tyre-floor contacts
    change_step: jax.Array  # () int32 policy step of the command change; NEVER: none
    change_task: jax.Array  # (2,) (v m/s, w rad/s) commanded from change_step on
    noise_key: jax.Array  # (2,) uint32 key of the observation noise (folded with the step)


def active(config) -> tuple[str, ...]:
    """The randomisations ``config`` switches on (names from RANDOMISATIONS)."""
    return tuple(n for n in RANDOMISATIONS if getattr(config, n) not in (None, 0, 0.0))


def nominal(config: EnvConfig) -> EnvConfig:
    """``config`` with every randomisation off, no task jitter, and a fixed start pose: its
    own if it has one (a start range of no width is part of the task, not a
    randomisation), else the paper's: the conditions ``eval.py`` and the trainer's
    evaluation judge a policy in unless asked otherwise."""
    off = EnvConfig()
    names = RANDOMISATIONS + ("command_change_steps", "task_jitter")
    pose = ("start_radius", "start_elevation", "start_azimuth")
    if any(getattr(config, n)[0] != getattr(config, n)[1] for n in pose):
        names += pose
    return dataclasses.replace(config, **{n: getattr(off, n) for n in names})


def union(configs) -> EnvConfig:
    """The first of ``configs`` with every randomisation any of them has switched on (the
    widest delay line): an env whose one compiled program runs episodes drawn from any of
    them (``LandingEnv.draw_domain(..., config=...)``). Fields other than the
    randomisations must agree."""
    first, *rest = configs
    for other in rest:
        differ = [f.name for f in dataclasses.fields(EnvConfig) if f.name not in RANDOMISATIONS
                  and f.name not in ("start_radius", "start_elevation", "start_azimuth",
                                     "command_change_steps")
                  and getattr(other, f.name) != getattr(first, f.name)]
        if differ:
            raise ValueError(f"configs differ beyond their randomisation: {', '.join(differ)}")
    out = {}
    for name in RANDOMISATIONS:
        on = [getattr(c, name) for c in configs if getattr(c, name) not in (None, 0, 0.0)]
        if on:
            out[name] = on[0]
    delays = [c.action_delay for c in configs if c.action_delay is not None]
    if delays:
        out["action_delay"] = (0, max(d[1] for d in delays))
    return dataclasses.replace(first, **out)


def _uniform(key, value_range, neutral):
    """A uniform draw from ``value_range`` (low, high); ``neutral`` where it is None."""
    if value_range is None:
        return jnp.asarray(neutral, jnp.float32)
    return jax.random.uniform(key, (), minval=value_range[0], maxval=value_range[1])


def box_task(key: jax.Array, box) -> jax.Array:
    """(v, w) (2,) uniform in ``box`` ((v_low, v_high), (w_low, w_high))."""
    low = jnp.asarray([box[0][0], box[1][0]], jnp.float32)
    high = jnp.asarray([box[0][1], box[1][1]], jnp.float32)
    return jax.random.uniform(key, (2,), minval=low, maxval=high)


def draw(config, key: jax.Array, task: jax.Array, wheel_friction0: float) -> Domain:
    """One episode's ``Domain`` from ``config``'s ranges; ``task`` (2,) is the episode's
    first task (a command change picks another), ``wheel_friction0`` the model's own
    tyre friction (what an off ``wheel_friction`` keeps).

    Each field has its own key (``fold_in(key, i)``), so switching one randomisation on
    leaves every other draw as it was: conditions of an evaluation differ in one thing.
    """
    c = config
    k = {name: jax.random.fold_in(key, i) for i, name in enumerate(_STREAMS)}
    low = jnp.asarray([c.start_radius[0], c.start_elevation[0], c.start_azimuth[0]], jnp.float32)
    high = jnp.asarray([c.start_radius[1], c.start_elevation[1], c.start_azimuth[1]], jnp.float32)
    pose = jax.random.uniform(k["start_pose"], (3,), minval=low, maxval=high)
    delay = jnp.zeros((), jnp.int32)
    if c.action_delay is not None:
        delay = jax.random.randint(k["action_delay"], (), c.action_delay[0], c.action_delay[1] + 1)
    noise = jnp.stack([_uniform(k["obs_noise_pos"], c.obs_noise_pos, 0.0),
                       _uniform(k["obs_noise_vel"], c.obs_noise_vel, 0.0)])
    task = jnp.asarray(task, jnp.float32)
    change_step, change_task = jnp.asarray(NEVER, jnp.int32), task
    if c.command_change_prob > 0:
        on = jax.random.bernoulli(k["change_on"], c.command_change_prob)
        lo, hi = c.command_change_steps
        change_step = jnp.where(on, jax.random.randint(k["change_step"], (), lo, hi + 1), NEVER)
        if c.task_box is not None:
            change_task = box_task(k["change_task"], c.task_box)
        else:  # another of the listed tasks: the next one if the draw hits the current
            tasks = jnp.asarray(c.tasks, jnp.float32)  # (T, 2)
            i = jax.random.randint(k["change_task"], (), 0, tasks.shape[0])
            i = jnp.where(jnp.all(tasks[i] == task), (i + 1) % tasks.shape[0], i)
            change_task = tasks[i]
    return Domain(
        start_pose=pose,
        action_delay=delay.astype(jnp.int32),
        obs_noise=noise,
        mass_scale=_uniform(k["mass_scale"], c.mass_scale, 1.0),
        thrust_scale=_uniform(k["thrust_scale"], c.thrust_scale, 1.0),
        wheel_friction=_uniform(k["wheel_friction"], c.wheel_friction, wheel_friction0),
        change_step=change_step.astype(jnp.int32),
        change_task=change_task,
        noise_key=k["noise"],
    )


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
    noise of the episode's sigmas on the relative position (0:3) and velocity (3:6), drawn
    from (episode, step); the task command (6:8) stays exact."""
    z = jax.random.normal(jax.random.fold_in(domain.noise_key, step), (6,))
    return obs.at[:6].add(jnp.repeat(domain.obs_noise, 3) * z)


def episode_model(model, domain: Domain, ids, config):
    """The MJX model of one episode: ``model`` with the drone's mass and inertia scaled,
    the rotors' actuator gain (force = gain x control, after the control's clip: the
    thrust at full throttle scales too) scaled and the tyre-floor pair friction set -- each
    only if ``config`` randomises it. ``ids``: models.SceneIds.

    Quantities MuJoCo derives from the mass at compile time stay nominal: the drone's
    ``body_invweight0`` (it only softens the feet's contacts a little) and the subtree
    masses (read by sensors this scene lacks).
    """
    if config.mass_scale is not None:
        b, s = ids.drone_body, domain.mass_scale
        model = model.replace(body_mass=model.body_mass.at[b].multiply(s),
                              body_inertia=model.body_inertia.at[b].multiply(s))
    if config.thrust_scale is not None:
        rotors = jnp.asarray(ids.rotor_actuators)
        model = model.replace(
            actuator_gainprm=model.actuator_gainprm.at[rotors, 0].multiply(domain.thrust_scale))
    if config.wheel_friction is not None:  # condim 3: the two tangential coefficients
        pairs = jnp.asarray(ids.wheel_pairs)
        model = model.replace(pair_friction=model.pair_friction.at[pairs, :2].set(domain.wheel_friction))
    return model


def changes_model(config) -> bool:
    """Whether ``episode_model`` changes anything for ``config`` (else: the model as is)."""
    return any(getattr(config, n) is not None for n in ("mass_scale", "thrust_scale", "wheel_friction"))
