"""Rotation conventions of the reference envs (``gymnasium_robotics.utils.rotations``) in jax.

Quaternions are (w, x, y, z). The Euler convention is the reference's (static axes, applied x, y, z), so
``quat2euler(euler2quat(e)) == e`` for pitch in (-pi/2, pi/2).
"""

from __future__ import annotations

import jax.numpy as jnp

_EPS4 = 4.0 * float(jnp.finfo(jnp.float32).eps)


def euler2quat(euler: jnp.ndarray) -> jnp.ndarray:
    """(..., 3) Euler angles -> (..., 4) quaternion, as ``gymnasium_robotics.utils.rotations.euler2quat``."""
    ai, aj, ak = euler[..., 2] / 2, -euler[..., 1] / 2, euler[..., 0] / 2
    si, sj, sk = jnp.sin(ai), jnp.sin(aj), jnp.sin(ak)
    ci, cj, ck = jnp.cos(ai), jnp.cos(aj), jnp.cos(ak)
    cc, cs = ci * ck, ci * sk
    sc, ss = si * ck, si * sk
    return jnp.stack(
        [cj * cc + sj * ss, cj * cs - sj * sc, -(cj * ss + sj * cc), cj * sc - sj * cs], axis=-1
    )


def quat2mat(quat: jnp.ndarray) -> jnp.ndarray:
    """(..., 4) quaternion (need not be unit) -> (..., 3, 3) rotation matrix."""
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    s = 2.0 / jnp.sum(quat * quat, axis=-1)
    X, Y, Z = x * s, y * s, z * s
    wX, wY, wZ = w * X, w * Y, w * Z
    xX, xY, xZ = x * X, x * Y, x * Z
    yY, yZ, zZ = y * Y, y * Z, z * Z
    rows = [
        [1.0 - (yY + zZ), xY - wZ, xZ + wY],
        [xY + wZ, 1.0 - (xX + zZ), yZ - wX],
        [xZ - wY, yZ + wX, 1.0 - (xX + yY)],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def mat2euler(mat: jnp.ndarray) -> jnp.ndarray:
    """(..., 3, 3) rotation matrix -> (..., 3) Euler angles, as the reference (including its gimbal branch)."""
    cy = jnp.sqrt(mat[..., 2, 2] ** 2 + mat[..., 1, 2] ** 2)
    regular = cy > _EPS4
    ez = jnp.where(
        regular, -jnp.arctan2(mat[..., 0, 1], mat[..., 0, 0]), -jnp.arctan2(-mat[..., 1, 0], mat[..., 1, 1])
    )
    ey = -jnp.arctan2(-mat[..., 0, 2], cy)
    ex = jnp.where(regular, -jnp.arctan2(mat[..., 1, 2], mat[..., 2, 2]), 0.0)
    return jnp.stack([ex, ey, ez], axis=-1)


def quat2euler(quat: jnp.ndarray) -> jnp.ndarray:
    return mat2euler(quat2mat(quat))
