"""A memo for results computed from a world's tensors, kept while those tensors are unchanged.

The world uses it twice, for speed only (each result is recomputed, with the same bits,
whenever it is dropped):

* the human policy's answer (:meth:`CrowdWorld.policy_actions
  <casn_marl.world.CrowdWorld.policy_actions>`), so that the step after a SARL lookahead
  reuses the lookahead's call instead of running ORCA again;
* the workers' observation tables, fixed within an episode
  (:func:`~casn_marl.world.rules.worker_observation_tables`).

"Unchanged" means the same objects, tensors at the same version: torch bumps a tensor's
``_version`` at every in-place edit (``world.position[0] += 1``, a reset's indexed
writes), and a replaced tensor is another object. The memo holds references to its
inputs with its key, so no other object can take their ids while the entry lives.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

__all__ = ["TensorMemo"]


class TensorMemo:
    """One cached value, valid while its inputs are the same objects, tensors among them
    at the same version.

    Args:
        guard_result: also drop the value once the result tensor itself was edited in
            place (for results handed out to callers that may write into them).
    """

    def __init__(self, guard_result: bool = False):
        self.guard_result = guard_result
        self._entry: tuple | None = None  # (key, inputs, value, result version)

    def get(self, tensors: Sequence[torch.Tensor], build: Callable, others: Sequence = ()):
        """The value for ``tensors`` (compared by identity and version) and ``others``
        (compared by identity): the kept one if still valid, else ``build()`` (kept in
        its place)."""
        value = self.peek(tensors, others)
        if value is None:
            value = build()
            self.put(tensors, value, others)
        return value

    def peek(self, tensors: Sequence[torch.Tensor], others: Sequence = ()):
        """The kept value if it is valid for these inputs, else None (nothing is built)."""
        entry = self._entry
        if entry is None or entry[0] != _key(tensors, others):
            return None
        value = entry[2]
        return value if not self.guard_result or value._version == entry[3] else None

    def put(self, tensors: Sequence[torch.Tensor], value, others: Sequence = ()) -> None:
        """Keep ``value`` as the one for these inputs (in place of any other)."""
        version = value._version if self.guard_result else None
        self._entry = (_key(tensors, others), (tuple(tensors), tuple(others)), value, version)

    def clear(self) -> None:
        """Forget the kept value."""
        self._entry = None


def _key(tensors: Sequence[torch.Tensor], others: Sequence) -> tuple:
    return [(id(t), t._version) for t in tensors], [id(x) for x in others]
