"""SARL networks (Chen et al. 2019) for the robot, and their TorchRL wrappers.

What TorchRL provides and is used as is: :class:`~tensordict.nn.TensorDictModule` and
:class:`~torchrl.modules.ValueOperator` to read the ``("robot", "observation", ...)`` keys,
:class:`~torchrl.modules.QValueModule` for the greedy action of a Q-network, and
:class:`~torchrl.modules.ProbabilisticActor` for a sampled categorical policy (TRPO/PPO).

What is hand-written, and why: the SARL encoder itself (TorchRL has no attention-pooling
crowd encoder), with CrowdNav's sizes, and a *masked* attention so that 5- and 10-worker
crowds share a batch (CrowdNav's own mask, ``scores != 0``, is a hack that a zero score
breaks). One set of weights serves any number of worker slots ``N``, and every module
accepts arbitrary leading dims (``[B]``, ``[B, T]``, ``[B, 81]`` lookahead candidates, or a
group agent dim of 1 as PettingZoo-style TorchRL envs carry).

The per-worker input is CrowdNav's joint state, ``[robot_state (6), worker row (k)]``, with
``k = 11`` when the worker type and zone are observed (7 otherwise, CrowdNav's 13 in all).

On a site the robot also observes the nearest obstacle segments as rows of the same
columns (``obstacles [..., K, k]`` + ``obstacle_mask [..., K]``, :data:`EXTRA_ROW_PARTS`):
the networks take them as extra rows after the workers', so one set of weights runs in the
open world (no such rows) and on a site, and learns from them there.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Categorical, Composite, OneHot, TensorSpec
from torchrl.modules import (
    MaskedCategorical,
    MaskedOneHotCategorical,
    OneHotCategorical,
    ProbabilisticActor,
    QValueModule,
    ValueOperator,
)

from .actions import N_ACTIONS
from .world import ROBOT_STATE_DIM, worker_row_dim

__all__ = [
    "OBSERVATION_KEYS",
    "observation_keys",
    "EXTRA_ROW_PARTS",
    "network_keys",
    "merge_rows",
    "group_action_spec",
    "SARLEncoder",
    "SARLNet",
    "SARLValueNet",
    "SARLQNet",
    "SARLPolicyNet",
    "mlp",
    "drop_empty_slots",
    "make_value_module",
    "make_qvalue_module",
    "make_qvalue_actor",
    "make_policy_module",
    "make_categorical_actor",
    "make_actor_critic",
]


def observation_keys(group: str = "robot") -> list[tuple[str, str, str]]:
    """The three observation entries of ``group``, in the networks' argument order."""
    return [(group, "observation", k) for k in ("robot_state", "workers", "worker_mask")]


#: Further row groups the networks take after the workers' rows where present, as
#: ``(rows, mask)`` observation names: rows ``[..., K, k]`` of the workers' columns.
EXTRA_ROW_PARTS = (("obstacles", "obstacle_mask"), ("equipment", "equipment_mask"))


def network_keys(group: str = "robot") -> list[tuple[str, str, str]]:
    """Every observation entry the networks read, in their argument order: the three of
    :func:`observation_keys`, then the optional :data:`EXTRA_ROW_PARTS` (None where an
    observation lacks them: the open world)."""
    extra = [(group, "observation", k) for pair in EXTRA_ROW_PARTS for k in pair]
    return [*observation_keys(group), *extra]


def merge_rows(workers: torch.Tensor, worker_mask: torch.Tensor, *extra):
    """``(rows [..., N + K, k], mask [..., N + K])``: the workers' rows and mask followed
    by each present ``(rows [..., K, k], mask [..., K])`` pair of ``extra`` (flattened
    pairs; None entries are absent groups). Unchanged without any."""
    pairs = [(extra[i], extra[i + 1]) for i in range(0, len(extra), 2) if extra[i] is not None]
    if not pairs:
        return workers, worker_mask
    rows = torch.cat([workers, *(r.to(workers.dtype) for r, _ in pairs)], dim=-2)
    mask = torch.cat([worker_mask.to(torch.bool), *(m.to(torch.bool) for _, m in pairs)], -1)
    return rows, mask


#: The robot's observation keys in a TorchRL TensorDict.
OBSERVATION_KEYS = observation_keys()


def mlp(in_features: int, dims: Sequence[int], last_relu: bool = False) -> nn.Sequential:
    """CrowdNav's ``mlp``: Linear layers with ReLU between them (and after the last one
    when ``last_relu``)."""
    layers: list[nn.Module] = []
    for i, out_features in enumerate(dims):
        layers.append(nn.Linear(in_features, out_features))
        if i < len(dims) - 1 or last_relu:
            layers.append(nn.ReLU())
        in_features = out_features
    return nn.Sequential(*layers)


def _slots_in_use(mask: torch.Tensor) -> int:
    """Slots up to the last one active anywhere in ``mask [..., N]``; ``N`` where the
    batch cannot be read (under ``vmap``, as TorchRL's two-pass GAE runs, or
    ``torch.compile``), since slicing by a data-dependent size is impossible there."""
    n_slots = mask.shape[-1]
    if (
        n_slots == 0
        or mask.numel() == 0
        or torch.compiler.is_compiling()
        or torch._C._functorch.is_batchedtensor(mask)
    ):
        return n_slots
    used = mask.reshape(-1, n_slots).any(0).nonzero()  # [n_used, 1], ascending
    return int(used[-1]) + 1 if len(used) else 0


def drop_empty_slots(workers: torch.Tensor, mask: torch.Tensor):
    """``workers [..., N, k]`` and ``mask [..., N]`` without the slots past the last worker
    active anywhere in the batch (active workers fill the first slots), which add nothing
    to a SARL encoder's output or gradients. Unchanged where the batch cannot be read
    (under ``vmap`` or ``torch.compile``)."""
    n = _slots_in_use(mask)
    if n < mask.shape[-1]:
        return workers[..., :n, :], mask[..., :n]
    return workers, mask


class SARLEncoder(nn.Module):
    """SARL's crowd encoder: pairwise embeddings, masked attention pooling.

    Args:
        worker_dim: k, columns of a worker row (11 with type and zone, 7 without).
        robot_state_dim: columns of the robot state (6).
        mlp1_dims: pairwise embedding ``6 + k -> 150 -> 100`` (ReLU after the last too).
        mlp2_dims: per-worker feature ``100 -> 100 -> 50``.
        attention_dims: score of ``[embedding, masked mean embedding]`` ``200 -> 100 -> 100 -> 1``.
        with_global_state: feed the masked mean embedding to the attention (CrowdNav: yes).

    Attributes:
        out_features: ``robot_state_dim + mlp2_dims[-1]`` (56), the joint feature size.
    """

    def __init__(
        self,
        worker_dim: int = worker_row_dim(True),
        robot_state_dim: int = ROBOT_STATE_DIM,
        mlp1_dims: Sequence[int] = (150, 100),
        mlp2_dims: Sequence[int] = (100, 50),
        attention_dims: Sequence[int] = (100, 100, 1),
        with_global_state: bool = True,
    ):
        super().__init__()
        if attention_dims[-1] != 1:
            raise ValueError(f"attention_dims: the last layer must score 1, got {attention_dims}")
        self.worker_dim = worker_dim
        self.robot_state_dim = robot_state_dim
        self.with_global_state = with_global_state
        self.mlp1 = mlp(robot_state_dim + worker_dim, mlp1_dims, last_relu=True)
        self.mlp2 = mlp(mlp1_dims[-1], mlp2_dims)
        self.attention = mlp(mlp1_dims[-1] * (2 if with_global_state else 1), attention_dims)
        self.out_features = robot_state_dim + mlp2_dims[-1]

    def forward(
        self,
        robot_state: torch.Tensor,
        workers: torch.Tensor,
        worker_mask: torch.Tensor,
        *extra: torch.Tensor | None,
        return_weights: bool = False,
    ):
        """Encode a crowd.

        Args:
            robot_state: ``[..., 6]``.
            workers: ``[..., N, k]`` rows (any N, including 0).
            worker_mask: ``[..., N]`` bool, the active workers.
            *extra: further ``rows [..., K, k], mask [..., K]`` pairs taken as extra rows
                (:data:`EXTRA_ROW_PARTS`: the obstacles); None for an absent pair. The
                weights then cover ``N + K`` rows.
            return_weights: also return the attention weights.

        Returns:
            ``[..., 6 + 50]`` robot state and attention-pooled crowd feature; with
            ``return_weights``, also ``[..., N]`` weights (0 on inactive workers, all 0
            when none is active, so the pooled feature is then 0).
        """
        workers, worker_mask = merge_rows(workers, worker_mask, *extra)
        mask = worker_mask.to(torch.bool)
        n_slots = mask.shape[-1]
        # A 5-worker curriculum stage with room for 20 pays for 5 slots, not 20.
        workers, mask = drop_empty_slots(workers, mask)
        n = mask.shape[-1]
        # mlp1's first layer on [robot_state, worker] splits into a per-frame and a
        # per-worker product, so the robot part is computed once per frame, not N times.
        first = self.mlp1[0]
        r = robot_state.shape[-1]
        embedding = torch.nn.functional.linear(workers, first.weight[:, r:], first.bias)
        embedding = embedding + torch.nn.functional.linear(
            robot_state, first.weight[:, :r]
        ).unsqueeze(-2)
        embedding = self.mlp1[1:](embedding)  # [..., N, 100]
        feature = self.mlp2(embedding)  # [..., N, 50]
        weight = mask.unsqueeze(-1).to(embedding.dtype)
        att = self.attention[0]
        d = embedding.shape[-1]
        hidden = torch.nn.functional.linear(embedding, att.weight[:, :d], att.bias)
        if self.with_global_state:
            # Mean over the active workers only; clamp so an empty crowd gives 0, not NaN.
            # Its share of the first attention layer is per frame, added to every worker.
            count = weight.sum(dim=-2, keepdim=True).clamp_min(1.0)
            mean = (embedding * weight).sum(dim=-2, keepdim=True) / count
            hidden = hidden + torch.nn.functional.linear(mean, att.weight[:, d:])
        scores = self.attention[1:](hidden).squeeze(-1)  # [..., N]
        # A finite fill, not -inf: with no active worker the softmax stays finite
        # (uniform), and the mask below then zeroes every weight.
        scores = scores.masked_fill(~mask, torch.finfo(scores.dtype).min)
        weights = torch.softmax(scores, dim=-1) * mask
        pooled = (weights.unsqueeze(-1) * feature).sum(dim=-2)  # [..., 50]
        out = torch.cat([robot_state, pooled], dim=-1)
        if not return_weights:
            return out
        return out, torch.nn.functional.pad(weights, (0, n_slots - n))


class SARLNet(nn.Module):
    """The SARL encoder followed by mlp3, ``[robot_state, pooled] -> 150 -> 100 -> 100 -> out``.

    Args:
        out_features: 1 for a state value, 81 for Q-values or policy logits.
        worker_dim: k (11 with type and zone, 7 without).
        mlp3_dims: hidden sizes of mlp3 (CrowdNav: 150, 100, 100).
        **encoder_kwargs: passed to :class:`SARLEncoder`.
    """

    def __init__(
        self,
        out_features: int,
        worker_dim: int = worker_row_dim(True),
        mlp3_dims: Sequence[int] = (150, 100, 100),
        **encoder_kwargs,
    ):
        super().__init__()
        self.encoder = SARLEncoder(worker_dim, **encoder_kwargs)
        self.mlp3 = mlp(self.encoder.out_features, [*mlp3_dims, out_features])
        self.out_features = out_features

    def forward(
        self,
        robot_state: torch.Tensor,
        workers: torch.Tensor,
        worker_mask: torch.Tensor,
        *extra: torch.Tensor | None,
    ) -> torch.Tensor:
        """``robot_state [..., 6]``, ``workers [..., N, k]``, ``worker_mask [..., N]``
        (and optional extra row groups, :meth:`SARLEncoder.forward`) ->
        ``[..., out_features]``."""
        return self.mlp3(self.encoder(robot_state, workers, worker_mask, *extra))


class SARLValueNet(SARLNet):
    """CrowdNav's SARL value network: ``-> [..., 1]``."""

    def __init__(self, worker_dim: int = worker_row_dim(True), **kwargs):
        super().__init__(1, worker_dim, **kwargs)


class SARLQNet(SARLNet):
    """SARL encoder with 81 Q-values, one per CrowdNav action: ``-> [..., 81]``."""

    def __init__(
        self, worker_dim: int = worker_row_dim(True), n_actions: int = N_ACTIONS, **kwargs
    ):
        super().__init__(n_actions, worker_dim, **kwargs)


class SARLPolicyNet(SARLNet):
    """SARL encoder with 81 action logits: ``-> [..., 81]``."""

    def __init__(
        self, worker_dim: int = worker_row_dim(True), n_actions: int = N_ACTIONS, **kwargs
    ):
        super().__init__(n_actions, worker_dim, **kwargs)


# -- TorchRL wrappers --------------------------------------------------------------------------
def make_value_module(
    net: nn.Module | None = None, *, worker_dim: int = worker_row_dim(True), group: str = "robot"
) -> ValueOperator:
    """A :class:`~torchrl.modules.ValueOperator` writing ``(group, "state_value")`` ``[..., 1]``.

    Args:
        net: the value network (default: a fresh :class:`SARLValueNet`).
        worker_dim: k, when ``net`` is built here.
        group: the TensorDict group holding the observation.
    """
    net = SARLValueNet(worker_dim) if net is None else net
    return ValueOperator(net, in_keys=network_keys(group), out_keys=[(group, "state_value")])


def make_qvalue_module(
    net: nn.Module | None = None, *, worker_dim: int = worker_row_dim(True), group: str = "robot"
) -> TensorDictModule:
    """A module writing ``(group, "action_value")`` ``[..., 81]`` from a :class:`SARLQNet`."""
    net = SARLQNet(worker_dim) if net is None else net
    return TensorDictModule(net, in_keys=network_keys(group), out_keys=[(group, "action_value")])


def make_policy_module(
    net: nn.Module | None = None, *, worker_dim: int = worker_row_dim(True), group: str = "robot"
) -> TensorDictModule:
    """A module writing ``(group, "logits")`` ``[..., 81]`` from a :class:`SARLPolicyNet`."""
    net = SARLPolicyNet(worker_dim) if net is None else net
    return TensorDictModule(net, in_keys=network_keys(group), out_keys=[(group, "logits")])


def group_action_spec(action_spec: TensorSpec, group: str = "robot") -> Composite:
    """Normalise an action spec to the *group's* spec that TorchRL's actors expect.

    Accepts the env's full action spec (``Composite(robot=Composite(action=...))``), the
    group's own spec (``Composite(action=...)``) or the leaf (``Categorical(81)``,
    ``Categorical(81, shape=(1,))``, ``OneHot(81, shape=(1, 81))``), and returns
    ``Composite(robot=Composite(action=leaf, shape=agent_shape))``, where ``agent_shape`` is
    the leaf's per-sample shape (``()`` or ``(1,)``). QValueModule's shape check then
    expects the action to have exactly the Q-values' leading dims, whatever they are.
    """
    leaf = action_spec
    if isinstance(leaf, Composite):
        if (group, "action") in leaf.keys(include_nested=True):
            leaf = leaf[group, "action"]
        elif "action" in leaf.keys():
            leaf = leaf["action"]
        else:
            raise KeyError(
                f"action_spec: no ({group!r}, 'action') nor 'action' entry in {action_spec}"
            )
    if isinstance(leaf, OneHot):
        agent_shape = leaf.shape[:-1]
    elif isinstance(leaf, Categorical):
        agent_shape = leaf.shape
    else:
        raise TypeError(
            f"action_spec: expected a Categorical or OneHot action, got {type(leaf).__name__}"
        )
    return Composite({group: Composite({"action": leaf}, shape=agent_shape)})


def make_qvalue_actor(
    action_spec: TensorSpec,
    net: nn.Module | None = None,
    *,
    worker_dim: int = worker_row_dim(True),
    group: str = "robot",
    action_mask: bool = False,
) -> TensorDictSequential:
    """Greedy Q-value actor: SARL Q-network then :class:`~torchrl.modules.QValueModule`.

    Args:
        action_spec: the env's full, group or leaf action spec (see :func:`group_action_spec`).
        net: a Q-network (default: a fresh :class:`SARLQNet` with ``action_spec.n`` outputs).
        worker_dim: k, when ``net`` is built here.
        group: the TensorDict group.
        action_mask: the greedy action among those ``(group, "observation",
            "action_mask")`` allows (QValueModule's ``action_mask_key``), for a world with
            ``robot_action_mask``.

    Returns:
        A module writing ``(group, "action_value")`` ``[..., 81]``, ``(group, "action")``
        (an index ``[...]``, or one-hot ``[..., 81]`` for a OneHot spec) and
        ``(group, "chosen_action_value")`` ``[..., 1]``. Wrap it in
        :class:`~torchrl.modules.EGreedyModule` for exploration.
    """
    spec = group_action_spec(action_spec, group)
    leaf = spec[group, "action"]
    if net is None:
        net = SARLQNet(worker_dim, n_actions=leaf.space.n)
    qnet = make_qvalue_module(net, group=group)
    greedy = QValueModule(
        action_space="one_hot" if isinstance(leaf, OneHot) else "categorical",
        action_value_key=(group, "action_value"),
        out_keys=[(group, "action"), (group, "action_value"), (group, "chosen_action_value")],
        spec=spec,
        action_mask_key=(group, "observation", "action_mask") if action_mask else None,
    )
    return TensorDictSequential(qnet, greedy)


def make_categorical_actor(
    action_spec: TensorSpec,
    net: nn.Module | None = None,
    *,
    worker_dim: int = worker_row_dim(True),
    group: str = "robot",
    return_log_prob: bool = True,
    action_mask: bool = False,
) -> ProbabilisticActor:
    """Sampled categorical policy for TRPO/PPO: SARL logits and a
    :class:`~torchrl.modules.ProbabilisticActor`.

    A Categorical spec gives :class:`torch.distributions.Categorical` (index actions), a
    OneHot spec TorchRL's :class:`~torchrl.modules.OneHotCategorical`.

    Args:
        action_spec: the env's full, group or leaf action spec.
        net: a logits network (default: a fresh :class:`SARLPolicyNet`).
        worker_dim: k, when ``net`` is built here.
        group: the TensorDict group.
        return_log_prob: write ``(group, "action_log_prob")`` (TorchRL 0.15 keeps
            log-probs per group: ``composite_lp_aggregate()`` is False by default).
        action_mask: sample among the actions ``(group, "observation", "action_mask")``
            allows (TorchRL's :class:`~torchrl.modules.MaskedCategorical`, or
            ``MaskedOneHotCategorical``), for a world with ``robot_action_mask``.

    Returns:
        An actor writing ``(group, "logits")`` ``[..., 81]``, ``(group, "action")`` and
        ``(group, "action_log_prob")`` with the action's leading dims.
    """
    spec = group_action_spec(action_spec, group)
    leaf = spec[group, "action"]
    if net is None:
        net = SARLPolicyNet(worker_dim, n_actions=leaf.space.n)
    one_hot = isinstance(leaf, OneHot)
    in_keys = {"logits": (group, "logits")}
    if action_mask:
        in_keys["mask"] = (group, "observation", "action_mask")
        distribution = MaskedOneHotCategorical if one_hot else MaskedCategorical
    else:
        distribution = OneHotCategorical if one_hot else torch.distributions.Categorical
    return ProbabilisticActor(
        make_policy_module(net, group=group),
        in_keys=in_keys,
        out_keys=[(group, "action")],
        spec=spec,
        distribution_class=distribution,
        return_log_prob=return_log_prob,
        log_prob_key=(group, "action_log_prob"),
    )


def make_actor_critic(
    action_spec: TensorSpec,
    *,
    worker_dim: int = worker_row_dim(True),
    group: str = "robot",
    action_mask: bool = False,
) -> tuple[ProbabilisticActor, ValueOperator]:
    """A fresh SARL categorical actor (masked with ``action_mask``) and SARL value module
    (PPO, TRPO)."""
    return (
        make_categorical_actor(
            action_spec, worker_dim=worker_dim, group=group, action_mask=action_mask
        ),
        make_value_module(worker_dim=worker_dim, group=group),
    )
