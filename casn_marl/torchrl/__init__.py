"""The TorchRL view, ``casn_marl.torchrl.CASNEnv``: B environments as one batched TorchRL
env (:mod:`casn_marl.torchrl.casn_env`).

A package, so that the module that runs the env is named for it (``casn_env.py``) rather
than for its dependency; the public path ``casn_marl.torchrl.CASNEnv`` is unchanged.
"""

from .casn_env import INFO_KEYS, CASNEnv, HumanPolicyModule
from .features import RelativeWorkerObservation

__all__ = ["CASNEnv", "HumanPolicyModule", "INFO_KEYS", "RelativeWorkerObservation"]
