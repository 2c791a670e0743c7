"""The workers' collision courses: a term of the dense worker reward
(``worker_course_weight``, :func:`~casn_marl.world.rules.worker_step`), on torch tensors or
on the host's numpy arrays (:mod:`casn_marl.arrays`)."""

from __future__ import annotations

from ..arrays import namespace

__all__ = ["course_penalty"]


def _course_depth(p, u, radius, horizon: float):
    """How deeply each pair of workers would overlap at their closest approach within
    ``horizon`` seconds if both kept their velocities: ``[B, N, N]`` in [0, 1], 1 - the
    closest distance over the radius sum (0 when they stay apart, 1 when they would meet
    centre on centre).

    Args:
        p, u: ``[B, N, N, 2]`` worker j's position and velocity relative to worker i's.
        radius: ``[B, N]`` (m).
        horizon: seconds ahead.
    """
    xp = namespace(p)
    closing = -(p[..., 0] * u[..., 0] + p[..., 1] * u[..., 1])
    speed2 = u[..., 0] * u[..., 0] + u[..., 1] * u[..., 1]
    # The time of the closest approach, within [0, horizon] (0 for a pair at rest).
    t = xp.clip(closing / xp.clamp_min(speed2, 1e-12), 0.0, horizon)
    closest = xp.norm(p + u * t[..., None])
    reach = radius[:, :, None] + radius[:, None, :]
    return xp.clamp_min(1.0 - closest / reach, 0.0)


def course_penalty(position, velocity, radius, active, horizon: float):
    """Each worker's share of the collision courses it is on, ``[B, N]`` (0 to N - 1).

    For every pair of active workers, the depth by which they would overlap at their
    closest approach within ``horizon`` seconds, both keeping their velocities (0 to 1:
    1 - the closest distance over the radius sum), is split between the two by their
    shares of the closing speed: a worker standing while another walks into it pays
    nothing, one walking into a standing worker pays it all, two walking head on pay
    half each, and two that overlap without closing in (standing, or parting) pay half
    each of their overlap now. Each worker's shares are summed over the others.

    Args:
        position, velocity: ``[B, N, 2]`` the workers' after the step (m, m/s).
        radius, active: ``[B, N]``.
        horizon: seconds ahead (``config.worker_course_horizon``).
    """
    xp = namespace(position)
    p = position[:, None, :, :] - position[:, :, None, :]  # [B, N, N, 2]: j from i
    u = velocity[:, None, :, :] - velocity[:, :, None, :]
    depth = _course_depth(p, u, radius, horizon)
    # Closing speeds (times the distance) of i toward j and of j toward i.
    own = xp.clamp_min(
        velocity[:, :, None, 0] * p[..., 0] + velocity[:, :, None, 1] * p[..., 1], 0.0
    )
    other = xp.clamp_min(
        -(velocity[:, None, :, 0] * p[..., 0] + velocity[:, None, :, 1] * p[..., 1]), 0.0
    )
    # Neither closing in (standing, or parting while still overlapping): half each.
    closing = own + other
    share = xp.where(closing > 0, own / xp.clamp_min(closing, 1e-12), 0.5)
    pair = active[:, :, None] & active[:, None, :] & (xp.eye(active.shape[-1], position) < 0.5)
    return xp.sum(xp.where(pair, share * depth, 0.0), -1)
