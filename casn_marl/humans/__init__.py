"""Human (worker) policies behind one interface, looked up by name.

Built in: ``orca`` (batched, ours), ``rvo2`` (the pyrvo reference; needs the ``rvo2``
extra), ``social_force``, ``constant_velocity``, ``linear`` and ``static``. Register
your own with :func:`register_human_policy`, or pass a callable or TensorDict module.
"""

from .base import (
    CROWD_STATE_TENSORS,
    CrowdState,
    HumanPolicy,
    TensorDictHumanPolicy,
    available_human_policies,
    crowd_tensordict,
    make_human_policy,
    preferred_velocity,
    register_human_policy,
)
from .policies import (
    ConstantVelocityPolicy,
    LinearPolicy,
    ORCAPolicy,
    SocialForcePolicy,
    StaticPolicy,
)


def _rvo2_factory(config=None, **kwargs):
    from .rvo2 import RVO2Policy

    return RVO2Policy(config, **kwargs)


register_human_policy("rvo2", _rvo2_factory)


def __getattr__(name):
    # ``from casn_marl.humans import RVO2Policy`` imports pyrvo only when asked for.
    if name == "RVO2Policy":
        from .rvo2 import RVO2Policy

        return RVO2Policy
    raise AttributeError(name)


__all__ = [
    "CROWD_STATE_TENSORS",
    "CrowdState",
    "HumanPolicy",
    "TensorDictHumanPolicy",
    "available_human_policies",
    "crowd_tensordict",
    "make_human_policy",
    "preferred_velocity",
    "register_human_policy",
    "ORCAPolicy",
    "SocialForcePolicy",
    "ConstantVelocityPolicy",
    "LinearPolicy",
    "StaticPolicy",
    "RVO2Policy",
]
