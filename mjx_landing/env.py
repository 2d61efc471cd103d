"""The task-conditioned landing environment on Brax's ``Env`` API over MJX."""

import dataclasses

import jax
import jax.numpy as jnp
from brax.envs import base
from mujoco import mjx

from mjx_landing import physics as P
from mjx_landing import rewards
from mjx_landing.config import EnvConfig

OBSERVATION_NAMES = (
    "rel_pos_x", "rel_pos_y", "rel_pos_z", "rel_vel_x", "rel_vel_y", "rel_vel_z",
    "cmd_speed", "cmd_turn_rate",
)
ACTION_NAMES = ("offset_x", "offset_y", "offset_z")
TERMINATIONS = ("landed", "collided", "out_of_bounds", "nonfinite")
PAPER_DISCOUNT = 0.9  # gamma of the paper, for the shaping term when none is given
METRICS = TERMINATIONS + ("timed_out", "time_to_land", "touchdown_offset")


class LandingEnv(base.Env):
    """Land a Crazyflie on a moving Husky; one policy for every (speed, turn rate) task.

    Observation (8,), world frame, eq. 2 of the paper:

    | index | name            | unit  | meaning                                       |
    |-------|-----------------|-------|-----------------------------------------------|
    | 0-2   | rel_pos_{x,y,z} | m     | landing-area centre minus drone position      |
    | 3-5   | rel_vel_{x,y,z} | m/s   | landing-area velocity minus drone velocity    |
    | 6     | cmd_speed       | m/s   | commanded UGV speed of the task               |
    | 7     | cmd_turn_rate   | rad/s | commanded UGV turn rate of the task           |

    Action (3,) in [-1, 1]: the position offset divided by ``action_limit`` (0.2 m); the
    set-point drone position + offset is held for the policy step (10 controller steps).

    Episode ends: ``landed`` (inner area touched without a break for ``landing_steps``
    policy steps; the rotors stop), ``collided`` (floor, chassis, or the outer area without
    the inner one), ``out_of_bounds`` (farther than ``boundary``), ``nonfinite`` (the
    physics state broke: the reward is masked and the state rolled back). The time limit
    is a truncation set by Brax's ``EpisodeWrapper``; ``timed_out`` only reports it.

    ``state.info['task']`` (2,) holds the task; ``reset_with_task`` chooses it,
    ``reset`` draws one of ``config.tasks``.
    """

    def __init__(self, config: EnvConfig = EnvConfig(), physics: P.Physics | None = None):
        if config.shaping_discount is None:
            config = dataclasses.replace(config, shaping_discount=PAPER_DISCOUNT)
        self.config = config
        self.physics = physics or P.make_physics(config.control_dt, config.physics_dt)
        self._data0 = mjx.make_data(self.physics.model)
        self._tasks = jnp.asarray(config.tasks, dtype=jnp.float32)  # (T, 2)
        nominal = jnp.asarray(self.physics.ids.target_in_ugv) + self._data0.qpos[
            self.physics.ids.ugv_qpos : self.physics.ids.ugv_qpos + 3
        ]
        el, az = config.start_elevation, config.start_azimuth
        direction = jnp.array(
            [jnp.cos(el) * jnp.cos(az), jnp.cos(el) * jnp.sin(az), jnp.sin(el)]
        )
        self._nominal_start = nominal + config.start_radius * direction  # (3,)

    # --- Brax Env API --------------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        return len(OBSERVATION_NAMES)

    @property
    def action_size(self) -> int:
        return len(ACTION_NAMES)

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        """Policy interval, s."""
        return self.config.control_dt * self.config.control_steps

    @property
    def num_tasks(self) -> int:
        return len(self.config.tasks)

    def task(self, index):
        """(speed, turn rate) (2,) of training task ``index``."""
        return self._tasks[index]

    def reset(self, rng: jax.Array) -> base.State:
        rng, key = jax.random.split(rng)
        index = jax.random.randint(key, (), 0, self.num_tasks)
        return self.reset_with_task(rng, self._tasks[index])

    def reset_with_task(self, rng: jax.Array, task: jax.Array) -> base.State:
        """Starts an episode of ``task`` (2,) with a random start deviation."""
        rng, key = jax.random.split(rng)
        start = self.start_position(key)
        q = self.physics.ids.drone_qpos
        data = self._data0.replace(qpos=self._data0.qpos.at[q : q + 3].set(start))
        obs = self._observation(data, task)
        _, phi = rewards.reward_terms(
            obs[:6], 0.0, 0.0, self.config.reward_k, self.config.r_dock,
            self.config.shaping_discount, self.config.shaping_k,
        )
        zero = jnp.zeros(())
        info = {
            "task": jnp.asarray(task, dtype=jnp.float32),
            "controller": P.init_controller(),
            "inner_contact_steps": jnp.zeros((), dtype=jnp.int32),
            "policy_step": jnp.zeros((), dtype=jnp.int32),
            "phi": phi,
            "rng": rng,
        }
        metrics = {name: zero for name in METRICS}
        metrics.update({f"reward/{name}": zero for name in ("field", "dock", "shaping")})
        return base.State(data, obs, zero, zero, metrics, info)

    def start_position(self, key: jax.Array) -> jax.Array:
        """Nominal start (radius, elevation, azimuth) plus a uniform deviation per axis: (3,)."""
        dev = self.config.start_deviation
        return self._nominal_start + jax.random.uniform(key, (3,), minval=-dev, maxval=dev)

    def step(self, state: base.State, action: jax.Array) -> base.State:
        cfg = self.config
        offset = jnp.clip(action, -1.0, 1.0) * cfg.action_limit
        drone_pos, *_ = P.drone_pose(self.physics, state.pipeline_state)
        setpoint = drone_pos + offset
        task = state.info["task"]

        def control(carry, _):
            data, ctrl, contact_steps = carry
            data, ctrl, touched = P.control_step(self.physics, data, ctrl, setpoint, task)
            inner, outer, chassis, floor = touched
            contact_steps = jnp.where(inner, contact_steps + 1, 0)
            collided = floor | chassis | (outer & ~inner)
            return (data, ctrl, contact_steps), (collided, contact_steps)

        carry = (state.pipeline_state, state.info["controller"], state.info["inner_contact_steps"])
        (data, ctrl, contact_steps), (collided, contact_hist) = jax.lax.scan(
            control, carry, None, length=cfg.control_steps
        )
        finite = P.is_finite(data)
        obs = self._observation(data, task)
        finite &= jnp.all(jnp.isfinite(obs))
        # Roll a broken step back: physics, observation and controller integrators keep the
        # last finite values (the episode ends below), so no NaN reaches PPO or the metrics.
        keep = lambda new, old: jnp.where(finite, new, old)
        data = jax.tree.map(keep, data, state.pipeline_state)
        ctrl = jax.tree.map(keep, ctrl, state.info["controller"])
        contact_steps = keep(contact_steps, state.info["inner_contact_steps"])
        obs = keep(obs, state.obs)

        collided = jnp.any(collided) & finite
        landed = (jnp.max(contact_hist) >= cfg.landing_steps * cfg.control_steps) & ~collided & finite
        rel_pos = obs[:3]  # landing-area centre minus drone, of the (kept) state
        distance = jnp.linalg.norm(rel_pos)
        out_of_bounds = (distance > cfg.boundary) & ~collided & ~landed & finite
        terminated = landed | collided | out_of_bounds | ~finite
        policy_step = state.info["policy_step"] + 1

        terms, phi = rewards.reward_terms(
            obs[:6], landed.astype(jnp.float32), state.info["phi"], cfg.reward_k, cfg.r_dock,
            cfg.shaping_discount, cfg.shaping_k,
        )
        terms = {k: jnp.where(finite, v, 0.0) for k, v in terms.items()}
        reward = sum(terms.values())

        f32 = lambda b: b.astype(jnp.float32)
        metrics = {
            **state.metrics,
            "landed": f32(landed),
            "collided": f32(collided),
            "out_of_bounds": f32(out_of_bounds),
            "nonfinite": f32(~finite),
            "timed_out": f32((policy_step >= cfg.episode_length) & ~terminated),
            "time_to_land": f32(landed) * policy_step * self.dt,
            "touchdown_offset": jnp.where(landed, jnp.linalg.norm(rel_pos[:2]), 0.0),
            **{f"reward/{k}": v for k, v in terms.items()},
        }
        info = {
            **state.info,
            "controller": ctrl,
            "inner_contact_steps": contact_steps,
            "policy_step": policy_step,
            "phi": jnp.where(finite, phi, state.info["phi"]),
        }
        return state.replace(
            pipeline_state=data, obs=obs, reward=reward, done=f32(terminated),
            metrics=metrics, info=info,
        )

    # --- Observation ------------------------------------------------------------------------
    def _observation(self, data: mjx.Data, task: jax.Array) -> jax.Array:
        target_pos, target_vel = P.landing_target(self.physics, data)
        drone_pos, _, drone_vel, _ = P.drone_pose(self.physics, data)
        return jnp.concatenate([target_pos - drone_pos, target_vel - drone_vel, task])
