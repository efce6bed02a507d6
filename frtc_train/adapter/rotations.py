"""Batched, differentiable rotation conversions (torch).

Representations: ``axis_angle`` ``[..., 3]`` (rotation vector, radians), ``quaternion``
``[..., 4]`` (unit, order ``xyzw`` or ``wxyz``), ``euler`` ``[..., 3]`` (radians; convention
as SciPy: three distinct axes, lowercase = extrinsic, uppercase = intrinsic), and matrices
``[..., 3, 3]``. Internally quaternions are ``wxyz`` with ``w >= 0``.
"""

from __future__ import annotations

import math

import torch

from frtc_data.errors import FrtcUserError

REPRESENTATIONS = ("axis_angle", "quaternion", "euler")
_WIDTH = {"axis_angle": 3, "quaternion": 4, "euler": 3}
_EVEN = {(0, 1, 2), (1, 2, 0), (2, 0, 1)}
_EPS = 1e-24


def width(representation: str) -> int:
    """Number of numbers one rotation takes in ``representation``."""
    check_representation(representation)
    return _WIDTH[representation]


def check_representation(representation: str, euler: str = "xyz", order: str = "xyzw") -> None:
    """Raise FrtcUserError for an unknown representation, Euler convention or quaternion order."""
    if representation not in REPRESENTATIONS:
        raise FrtcUserError(
            f"rotation representation '{representation}' is not one of {', '.join(REPRESENTATIONS)}"
        )
    if representation == "euler":
        _euler_axes(euler)
    if representation == "quaternion" and order not in ("xyzw", "wxyz"):
        raise FrtcUserError(f"quaternion order '{order}' is not 'xyzw' or 'wxyz'")


def _safe_norm(v: torch.Tensor) -> torch.Tensor:
    """``|v|`` over the last dim with a finite gradient at zero: ``[..., k] -> [...]``."""
    return torch.sqrt(torch.clamp((v * v).sum(-1), min=_EPS))


def axis_angle_to_quaternion(v: torch.Tensor) -> torch.Tensor:
    """``[..., 3]`` rotation vectors -> ``[..., 4]`` wxyz quaternions."""
    theta = _safe_norm(v)
    scale = 0.5 * torch.sinc(theta / (2.0 * math.pi))  # sin(theta/2) / theta
    return torch.cat([torch.cos(theta / 2).unsqueeze(-1), v * scale.unsqueeze(-1)], dim=-1)


def quaternion_to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    """``[..., 4]`` wxyz quaternions -> ``[..., 3]`` rotation vectors (angle in [0, pi])."""
    q = q / _safe_norm(q).unsqueeze(-1)
    q = torch.where(q[..., :1] < 0, -q, q)
    w, xyz = q[..., 0], q[..., 1:]
    n = _safe_norm(xyz)
    angle = 2.0 * torch.atan2(n, w)
    small = n < 1e-6
    factor = torch.where(small, 2.0 / torch.clamp(w, min=1e-6), angle / torch.where(small, 1.0, n))
    return xyz * factor.unsqueeze(-1)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """``[..., 4]`` wxyz quaternions (normalised here) -> ``[..., 3, 3]``."""
    q = q / _safe_norm(q).unsqueeze(-1)
    w, x, y, z = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z),
        2 * (x * y - w * z),
        2 * (x * z + w * y),
        2 * (x * y + w * z),
        1 - 2 * (x * x + z * z),
        2 * (y * z - w * x),
        2 * (x * z - w * y),
        2 * (y * z + w * x),
        1 - 2 * (x * x + y * y),
    ]
    return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)


def matrix_to_quaternion(m: torch.Tensor) -> torch.Tensor:
    """``[..., 3, 3]`` rotation matrices -> ``[..., 4]`` wxyz quaternions with ``w >= 0``."""
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    t = torch.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1
    )
    s = torch.sqrt(torch.clamp(t, min=1e-12))  # 2 * |component| of the largest component
    d = 2.0 * s
    cands = torch.stack(
        [
            torch.stack([s[..., 0] / 2, (m21 - m12) / d[..., 0], (m02 - m20) / d[..., 0],
                         (m10 - m01) / d[..., 0]], -1),
            torch.stack([(m21 - m12) / d[..., 1], s[..., 1] / 2, (m01 + m10) / d[..., 1],
                         (m02 + m20) / d[..., 1]], -1),
            torch.stack([(m02 - m20) / d[..., 2], (m01 + m10) / d[..., 2], s[..., 2] / 2,
                         (m12 + m21) / d[..., 2]], -1),
            torch.stack([(m10 - m01) / d[..., 3], (m02 + m20) / d[..., 3], (m12 + m21) / d[..., 3],
                         s[..., 3] / 2], -1),
        ],
        dim=-2,
    )  # fmt: skip
    best = t.argmax(-1)[..., None, None].expand(*t.shape[:-1], 1, 4)
    q = torch.gather(cands, -2, best).squeeze(-2)
    q = q / _safe_norm(q).unsqueeze(-1)
    return torch.where(q[..., :1] < 0, -q, q)


def axis_angle_to_matrix(v: torch.Tensor) -> torch.Tensor:
    """``[..., 3]`` -> ``[..., 3, 3]``."""
    return quaternion_to_matrix(axis_angle_to_quaternion(v))


def matrix_to_axis_angle(m: torch.Tensor) -> torch.Tensor:
    """``[..., 3, 3]`` -> ``[..., 3]``."""
    return quaternion_to_axis_angle(matrix_to_quaternion(m))


def _euler_axes(convention: str) -> tuple[tuple[int, int, int], bool]:
    """``"xyz"`` -> ((0, 1, 2), intrinsic=False); raises for a bad convention."""
    lower = convention.lower()
    ok = len(lower) == 3 and set(lower) == {"x", "y", "z"}
    if not ok or not (convention.islower() or convention.isupper()):
        raise FrtcUserError(
            f"Euler convention '{convention}' is not supported: use three distinct axes, all "
            "lowercase (extrinsic, e.g. 'xyz') or all uppercase (intrinsic, e.g. 'ZYX')"
        )
    axes = tuple("xyz".index(c) for c in lower)
    return (axes[0], axes[1], axes[2]), convention.isupper()


def _elemental(axis: int, angle: torch.Tensor) -> torch.Tensor:
    """Rotation about one coordinate axis: ``[...] -> [..., 3, 3]``."""
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    if axis == 0:
        rows = [one, zero, zero, zero, c, -s, zero, s, c]
    elif axis == 1:
        rows = [c, zero, s, zero, one, zero, -s, zero, c]
    else:
        rows = [c, -s, zero, s, c, zero, zero, zero, one]
    return torch.stack(rows, -1).reshape(*angle.shape, 3, 3)


def euler_to_matrix(angles: torch.Tensor, convention: str) -> torch.Tensor:
    """``[..., 3]`` Euler angles -> ``[..., 3, 3]`` (SciPy's conventions)."""
    axes, intrinsic = _euler_axes(convention)
    mats = [_elemental(ax, angles[..., n]) for n, ax in enumerate(axes)]
    if intrinsic:
        return mats[0] @ mats[1] @ mats[2]
    return mats[2] @ mats[1] @ mats[0]


def matrix_to_euler(m: torch.Tensor, convention: str) -> torch.Tensor:
    """``[..., 3, 3]`` -> ``[..., 3]`` Euler angles (middle angle in [-pi/2, pi/2])."""
    axes, intrinsic = _euler_axes(convention)
    if not intrinsic:  # extrinsic xyz == intrinsic ZYX with the angles reversed
        return matrix_to_euler(m, convention[::-1].upper()).flip(-1)
    i, j, k = axes
    sign = 1.0 if axes in _EVEN else -1.0
    b = torch.asin(torch.clamp(sign * m[..., i, k], -1.0 + 1e-7, 1.0 - 1e-7))
    a = torch.atan2(-sign * m[..., j, k], m[..., k, k])
    c = torch.atan2(-sign * m[..., i, j], m[..., i, i])
    return torch.stack([a, b, c], -1)


def _to_wxyz(q: torch.Tensor, order: str) -> torch.Tensor:
    return q if order == "wxyz" else torch.cat([q[..., 3:], q[..., :3]], -1)


def _from_wxyz(q: torch.Tensor, order: str) -> torch.Tensor:
    return q if order == "wxyz" else torch.cat([q[..., 1:], q[..., :1]], -1)


def to_matrix(
    x: torch.Tensor, representation: str, *, euler: str = "xyz", order: str = "xyzw"
) -> torch.Tensor:
    """Any representation ``[..., k]`` -> ``[..., 3, 3]``."""
    if representation == "axis_angle":
        return axis_angle_to_matrix(x)
    if representation == "quaternion":
        return quaternion_to_matrix(_to_wxyz(x, order))
    return euler_to_matrix(x, euler)


def from_matrix(
    m: torch.Tensor, representation: str, *, euler: str = "xyz", order: str = "xyzw"
) -> torch.Tensor:
    """``[..., 3, 3]`` -> any representation ``[..., k]``."""
    if representation == "axis_angle":
        return matrix_to_axis_angle(m)
    if representation == "quaternion":
        return _from_wxyz(matrix_to_quaternion(m), order)
    return matrix_to_euler(m, euler)
