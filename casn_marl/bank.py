"""Deprecated: the crowd bank moved to :mod:`casn_marl.world.bank`; this alias module goes
in the next release.

``from casn_marl.bank import X`` keeps working for every name it exported, with a
:class:`DeprecationWarning` on import. Renamed there: ``clip_worker_velocity`` is
:func:`casn_marl.world.rules.cap_worker_velocity`.
"""

import warnings

from .world.bank import STATELESS_POLICIES, CrowdBank, banks_trajectories, pack_crowd, unpack_crowd
from .world.rules import cap_worker_velocity as clip_worker_velocity

warnings.warn(
    "casn_marl.bank is deprecated: import from casn_marl.world.bank",
    DeprecationWarning,
    stacklevel=2,
)

__all__ = [
    "STATELESS_POLICIES",
    "CrowdBank",
    "banks_trajectories",
    "clip_worker_velocity",
    "pack_crowd",
    "unpack_crowd",
]
