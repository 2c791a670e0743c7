"""Training algorithms on TorchRL modules that TorchRL itself does not ship.

- :class:`~casn_marl.algorithms.trpo.TRPO`: natural-gradient trust-region updates
  (TorchRL 0.15 has no TRPO);
- :mod:`~casn_marl.algorithms.sarl`: CrowdNav's SARL one-step lookahead over the 81 robot
  actions, batched over environments and candidates, and its TD target;
- :func:`~casn_marl.algorithms.critic_lookahead.critic_lookahead`: an actor-critic
  policy played by that lookahead on its critic, the actor as a prior;
- :func:`~casn_marl.algorithms.values.bootstrap_values`: GAE's state values in one pass
  of the critic instead of TorchRL's two.

DQN, PPO, GAE, collectors and replay buffers come from TorchRL directly.
"""

from .critic_lookahead import critic_lookahead
from .sarl import LookaheadResult, sarl_lookahead, sarl_value_target
from .trpo import TRPO, conjugate_gradient
from .values import bootstrap_values

__all__ = [
    "TRPO",
    "conjugate_gradient",
    "LookaheadResult",
    "sarl_lookahead",
    "sarl_value_target",
    "critic_lookahead",
    "bootstrap_values",
]
