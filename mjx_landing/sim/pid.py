"""Cascade PID for the quadrotor: position tracker -> attitude -> rate -> mixer.

The structure and gains of Luis & Le Ny (2016) as in gym-pybullet-drones' ``DSLPIDControl``,
in pure JAX: every function is side-effect free, the integrators live in ``PIDState`` and
everything works under ``jit`` and ``vmap``. The attitude and rate loops work in the PWM
domain of the Crazyflie firmware; the rate error uses the simulator's body rates (the DSL
code differentiates Euler angles instead).
"""

import dataclasses

import jax.numpy as jnp
import numpy as np
from brax import math as bmath
from flax import struct

from mjx_landing import constants as C

PWM2RPM_SCALE = 0.2685
PWM2RPM_CONST = 4070.3
MIN_PWM = 20000.0
MAX_PWM = 65535.0
# numpy, not jnp: an array made at import would start a JAX backend before
# jax.distributed.initialize could run (multi-host training, distributed.initialize).
# Columns: roll, pitch, yaw torque (PWM units); rows: rotors in constants.ROTOR_POSITIONS order.
MIXER = np.array([[-0.5, -0.5, -1.0], [-0.5, 0.5, 1.0], [0.5, 0.5, -1.0], [0.5, -0.5, 1.0]],
                 dtype=np.float32)


@dataclasses.dataclass(frozen=True)
class PIDGains:
    """Gains of the cascade.

    Position gains are DSLPIDControl's for the cf2x. Its attitude P and rate D gains are
    halved here: at our 50 Hz controller rate the original ones leave a 2 cm limit cycle
    after a 0.2 m step (10 % overshoot); halved, the ripple is 4 mm and the overshoot 6 %.
    The yaw rate D gain is halved too (1.2e4 -> 6e3): at 50 Hz the original makes the yaw
    loop unstable (rate-loop gain D * dyaw/dPWM / Izz * dt = 2.7 > 2; discrete spectral
    radius 1.8), leaving a period-2 yaw limit cycle bounded only by the torque clip
    (0.3 deg peak to peak after a diagonal step); with 6e3 the radius is 0.53.
    """

    pos_p: tuple[float, float, float] = (0.4, 0.4, 1.25)  # N/m
    pos_i: tuple[float, float, float] = (0.05, 0.05, 0.05)  # N/(m s)
    pos_d: tuple[float, float, float] = (0.2, 0.2, 0.5)  # N s/m
    pos_i_limit: tuple[float, float, float] = (2.0, 2.0, 0.15)  # m s
    att_p: tuple[float, float, float] = (35000.0, 35000.0, 60000.0)  # PWM per unit rotation error
    att_i: tuple[float, float, float] = (0.0, 0.0, 500.0)  # PWM per (unit error * s)
    att_i_limit: tuple[float, float, float] = (1.0, 1.0, 1500.0)
    rate_d: tuple[float, float, float] = (10000.0, 10000.0, 6000.0)  # PWM per rad/s
    torque_limit: float = 3200.0  # PWM
    mass: float = C.CF_MASS  # kg
    gravity: float = C.GRAVITY  # m/s^2
    kf: float = C.CF_KF  # N/RPM^2


@struct.dataclass
class PIDState:
    """Integrators of the cascade, carried functionally from one control step to the next."""

    pos_integral: jnp.ndarray  # (3,) integral of the position error, m s
    att_integral: jnp.ndarray  # (3,) integral of the rotation error


def init_state() -> PIDState:
    return PIDState(pos_integral=jnp.zeros(3), att_integral=jnp.zeros(3))


def position_tracker(gains, state, pos, vel, pos_setpoint, dt):
    """Thrust vector (world frame, N) that drives ``pos`` to ``pos_setpoint`` at zero velocity."""
    err = pos_setpoint - pos  # (3,)
    limit = jnp.asarray(gains.pos_i_limit)
    integral = jnp.clip(state.pos_integral + err * dt, -limit, limit)
    force = (
        jnp.asarray(gains.pos_p) * err
        + jnp.asarray(gains.pos_i) * integral
        - jnp.asarray(gains.pos_d) * vel
        + jnp.array([0.0, 0.0, gains.mass * gains.gravity])
    )
    return force, state.replace(pos_integral=integral)


def target_attitude(force, yaw=0.0):
    """Rotation matrix whose z axis is along ``force`` and whose heading is ``yaw``."""
    z_axis = force / jnp.maximum(jnp.linalg.norm(force), 1e-9)
    x_c = jnp.array([jnp.cos(yaw), jnp.sin(yaw), 0.0])
    y_axis = jnp.cross(z_axis, x_c)
    y_axis = y_axis / jnp.maximum(jnp.linalg.norm(y_axis), 1e-9)
    x_axis = jnp.cross(y_axis, z_axis)
    return jnp.stack([x_axis, y_axis, z_axis], axis=1)


def collective_thrust_pwm(gains, force, rotation):
    """Per-motor PWM that yields the projection of ``force`` on the body z axis."""
    thrust = jnp.maximum(0.0, force @ rotation[:, 2])
    rpm = jnp.sqrt(thrust / (4.0 * gains.kf))
    return (rpm - PWM2RPM_CONST) / PWM2RPM_SCALE


def attitude_error(rotation, target_rotation):
    """vee(R_d^T R - R^T R_d): the attitude loop's error, zero when aligned."""
    e = target_rotation.T @ rotation - rotation.T @ target_rotation
    return jnp.array([e[2, 1], e[0, 2], e[1, 0]])


def attitude_rate_torques(gains, state, rot_err, body_rates, dt):
    """Attitude loop (P, I on the rotation error) plus rate loop (D on body rates): PWM torques."""
    limit = jnp.asarray(gains.att_i_limit)
    integral = jnp.clip(state.att_integral - rot_err * dt, -limit, limit)
    torques = (
        -jnp.asarray(gains.att_p) * rot_err
        - jnp.asarray(gains.rate_d) * body_rates
        + jnp.asarray(gains.att_i) * integral
    )
    torques = jnp.clip(torques, -gains.torque_limit, gains.torque_limit)
    return torques, state.replace(att_integral=integral)


def mix(thrust_pwm, torques):
    """Mixer: per-rotor RPM from the collective PWM and the (roll, pitch, yaw) PWM torques."""
    pwm = jnp.clip(thrust_pwm + jnp.matmul(MIXER, torques), MIN_PWM, MAX_PWM)
    return PWM2RPM_SCALE * pwm + PWM2RPM_CONST


def cascade(gains, state, pos, quat, vel, body_rates, pos_setpoint, dt):
    """One controller step: rotor thrusts (4,) in N and the new integrator state.

    ``pos`` (3,) m, ``quat`` (4,) w-x-y-z, ``vel`` (3,) m/s world, ``body_rates`` (3,) rad/s.
    """
    rotation = bmath.quat_to_3x3(quat)
    force, state = position_tracker(gains, state, pos, vel, pos_setpoint, dt)
    target = target_attitude(force)
    thrust_pwm = collective_thrust_pwm(gains, force, rotation)
    torques, state = attitude_rate_torques(
        gains, state, attitude_error(rotation, target), body_rates, dt
    )
    rpm = mix(thrust_pwm, torques)
    return gains.kf * rpm**2, state
