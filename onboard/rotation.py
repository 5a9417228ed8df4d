"""Quaternion arithmetic on plain float tuples (w, x, y, z), Hamilton convention, body to
NED, as PX4's matrix library uses it (pure).

A module of no room: the simulator flies with it and the recording's Foxglove poses are
built with it, so reading a recording does not load the simulator."""

from __future__ import annotations

import math

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


def mul(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def conj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def normalized(q: Quat) -> Quat:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def rotate(q: Quat, v: Vec3) -> Vec3:
    """``R(q) v``: a body vector expressed in NED."""
    w, x, y, z = q
    # t = 2 q_vec x v ; v' = v + w t + q_vec x t
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    return (
        v[0] + w * tx + (y * tz - z * ty),
        v[1] + w * ty + (z * tx - x * tz),
        v[2] + w * tz + (x * ty - y * tx),
    )


def dcm_z(q: Quat) -> Vec3:
    """The body z axis in NED (third column of R(q))."""
    w, x, y, z = q
    return (2.0 * (w * y + x * z), 2.0 * (y * z - w * x), w * w - x * x - y * y + z * z)


def quat_integrate(q: Quat, rates: Vec3, dt: float) -> Quat:
    """``q * dq(rates dt)``: body rates applied over ``dt`` (axis-angle, as SIH does)."""
    wx, wy, wz = rates
    angle = math.sqrt(wx * wx + wy * wy + wz * wz) * dt
    if angle < 1e-12:
        return q
    s = math.sin(0.5 * angle) / (angle / dt)
    dq = (math.cos(0.5 * angle), wx * s, wy * s, wz * s)
    return normalized(mul(q, dq))


def from_two_vectors(src: Vec3, dst: Vec3) -> Quat:
    """The shortest rotation taking unit ``src`` to unit ``dst`` (PX4's Quatf(src, dst))."""
    cx = src[1] * dst[2] - src[2] * dst[1]
    cy = src[2] * dst[0] - src[0] * dst[2]
    cz = src[0] * dst[1] - src[1] * dst[0]
    d = src[0] * dst[0] + src[1] * dst[1] + src[2] * dst[2]
    if d < -1.0 + 1e-9:
        # opposite: rotate pi about any axis orthogonal to src
        ax = (0.0, -src[2], src[1]) if abs(src[0]) < 0.9 else (-src[1], src[0], 0.0)
        n = math.sqrt(ax[0] ** 2 + ax[1] ** 2 + ax[2] ** 2)
        return (0.0, ax[0] / n, ax[1] / n, ax[2] / n)
    return normalized((1.0 + d, cx, cy, cz))


def from_dcm_columns(bx: Vec3, by: Vec3, bz: Vec3) -> Quat:
    """Quaternion of the rotation matrix with columns ``bx, by, bz``."""
    m00, m11, m22 = bx[0], by[1], bz[2]
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        return normalized((0.25 * s, (by[2] - bz[1]) / s, (bz[0] - bx[2]) / s, (bx[1] - by[0]) / s))
    if m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        return normalized(((by[2] - bz[1]) / s, 0.25 * s, (by[0] + bx[1]) / s, (bz[0] + bx[2]) / s))
    if m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        return normalized(((bz[0] - bx[2]) / s, (by[0] + bx[1]) / s, 0.25 * s, (bz[1] + by[2]) / s))
    s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
    return normalized(((bx[1] - by[0]) / s, (bz[0] + bx[2]) / s, (bz[1] + by[2]) / s, 0.25 * s))


def from_euler(roll: float, pitch: float, yaw: float) -> Quat:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def to_euler(q: Quat) -> Vec3:
    """Roll, pitch, yaw (ZYX, rad)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)
