"""Skid-steer drive: commanded (v, omega) -> wheel speeds, closed on the chassis' motion.

Open-loop skid-steer kinematics turn a four-wheeled vehicle on high-friction ground far
slower than commanded (the wheels must skid sideways). Like a real UGV's firmware, which
closes the loop on odometry and the IMU, a PI on the measured forward speed and yaw rate
corrects the commands fed to the kinematics. Pure JAX, state carried functionally.
"""

import dataclasses

import jax.numpy as jnp
from flax import struct

from mjx_landing import constants as C


@dataclasses.dataclass(frozen=True)
class DriveGains:
    """Geometry and the speed/yaw-rate PI of the skid-steer drive."""

    track: float = C.HUSKY_TRACK  # m
    wheel_radius: float = C.HUSKY_WHEEL_RADIUS  # m
    speed_p: float = 1.0  # (m/s) per (m/s) of speed error
    speed_i: float = 2.0  # (m/s) per (m/s * s)
    yaw_p: float = 2.0  # (rad/s) per (rad/s) of yaw-rate error
    yaw_i: float = 8.0  # (rad/s) per (rad/s * s)
    integral_limit: float = 3.0  # clip of both integrators
    max_wheel_speed: float = C.HUSKY_MAX_SPEED / C.HUSKY_WHEEL_RADIUS  # rad/s: top speed at the rim


@struct.dataclass
class DriveState:
    integral: jnp.ndarray  # (2,) integrals of the speed and yaw-rate errors


def init_state() -> DriveState:
    return DriveState(integral=jnp.zeros(2))


def wheel_speeds(gains, speed, turn_rate):
    """Kinematic wheel speeds (4,) rad/s, order fl, rl, fr, rr (left = v - w W/2)."""
    left = (speed - turn_rate * gains.track / 2.0) / gains.wheel_radius
    right = (speed + turn_rate * gains.track / 2.0) / gains.wheel_radius
    return jnp.stack([left, left, right, right])


def closed_loop(gains, state, command, measured, dt):
    """Wheel speeds (4,) that drive the measured (v, omega) (2,) to the command (2,)."""
    err = command - measured
    integral = jnp.clip(state.integral + err * dt, -gains.integral_limit, gains.integral_limit)
    kp = jnp.array([gains.speed_p, gains.yaw_p])
    ki = jnp.array([gains.speed_i, gains.yaw_i])
    corrected = command + kp * err + ki * integral
    speeds = wheel_speeds(gains, corrected[0], corrected[1])
    speeds = jnp.clip(speeds, -gains.max_wheel_speed, gains.max_wheel_speed)
    return speeds, state.replace(integral=integral)
