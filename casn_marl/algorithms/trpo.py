"""Trust Region Policy Optimization (Schulman et al. 2015) on TorchRL modules.

TorchRL 0.15 ships PPO, A2C and friends but no TRPO loss or trainer. What it provides and
is used here as is: the :class:`~torchrl.modules.ProbabilisticActor` (its ``get_dist``
rebuilds the policy's distribution from a batch), :class:`~torchrl.objectives.value.GAE`
for advantages and value targets, and the collectors that produce the batches.

What is hand-written, and why: the natural-gradient step, which no TorchRL objective
expresses as a loss to minimise. :meth:`TRPO.update` takes the surrogate's gradient ``g``,
solves ``F s = g`` by conjugate gradient, where ``F`` is the Hessian of the mean
``KL(old || new)`` (the Fisher matrix) applied through a double ``torch.autograd.grad``,
scales the step to the trust region, ``sqrt(2 max_kl / s^T F s)``, and backtracks until the
measured KL is within ``max_kl`` *and* the surrogate improves; then it regresses the value
function on the GAE targets with Adam.

Keys: everything is read under one prefix, the value module's output group: a value
module writing ``("robot", "state_value")`` means ``("robot", "action")``,
``("next", "robot", "reward")``, ``("robot", "advantage")``... ; a plain ``"state_value"``
means root keys (a Gymnasium env). When the group's ``done``/``terminated`` flags are
missing (multi-agent envs often keep them at the root only), they are expanded from the
root ones to the reward's shape, as TorchRL's multi-agent tutorials do.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch.distributions import kl_divergence
from torch.nn.utils import parameters_to_vector
from torchrl.modules import ProbabilisticActor
from torchrl.objectives.value import GAE

from .values import bootstrap_values

__all__ = ["TRPO", "conjugate_gradient", "mean_kl"]


def mean_kl(old, new) -> torch.Tensor:
    """Mean ``KL(old || new)`` over the batch, finite for peaked categoricals.

    ``torch.distributions.kl_divergence`` of two Categoricals is ``inf`` wherever a
    probability underflows to exactly 0 in ``new`` but not in ``old`` (a 1e-40 mass moving
    to 1e-46), although that term is ~0. Cloned policies have logits down to -1e3, so
    every TRPO step looked infinitely far and the line search shrank it 64-fold (measured
    on CASN-TRPO). From the normalised logits the sum stays finite:
    ``sum p_old (log p_old - log p_new)``, over the actions ``old`` gives mass (a masked
    policy's others have no mass). Other distributions use ``kl_divergence``.
    """
    categorical = (torch.distributions.Categorical, torch.distributions.OneHotCategorical)
    if isinstance(old, categorical) and isinstance(new, categorical):
        # OneHotCategorical keeps its normalised logits on an inner Categorical.
        p, q = (getattr(d, "_categorical", d) for d in (old, new))
        terms = p.probs * (p.logits - q.logits)
        # A masked action (MaskedCategorical: logit -inf in both) adds 0, not 0 * NaN.
        return torch.where(p.probs > 0, terms, 0.0).sum(-1).mean()
    return kl_divergence(old, new).mean()


def conjugate_gradient(
    matvec: Callable[[torch.Tensor], torch.Tensor],
    b: torch.Tensor,
    iters: int = 10,
    tol: float = 1e-10,
) -> torch.Tensor:
    """Solve ``A x = b`` for a symmetric positive-definite ``A`` given only ``A v``.

    Args:
        matvec: ``v [P] -> A v [P]``.
        b: ``[P]`` right-hand side.
        iters: at most this many iterations (TRPO: 10 is plenty, the step is rescaled).
        tol: stop when the squared residual falls below it.

    Returns:
        ``[P]`` the approximate solution, starting from 0.
    """
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rr = r @ r
    for _ in range(iters):
        if rr < tol:
            break
        ap = matvec(p)
        alpha = rr / (p @ ap)
        x = x + alpha * p
        r = r - alpha * ap
        rr_new = r @ r
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


def _as_tuple(key: NestedKey) -> tuple[str, ...]:
    return key if isinstance(key, tuple) else (key,)


def _prefix(key: NestedKey) -> tuple[str, ...]:
    return _as_tuple(key)[:-1]


class TRPO:
    """TRPO updater for a TorchRL actor and value module.

    Args:
        actor: a :class:`~torchrl.modules.ProbabilisticActor` whose distribution has an
            analytic ``kl_divergence`` (Categorical, OneHotCategorical, Normal...).
        value: a TensorDict module writing the state value (its first out key).
        max_kl: the trust region, a bound on the mean ``KL(old || new)``.
        damping: added to the Fisher-vector product (``F + damping I``), for a
            well-conditioned conjugate gradient.
        cg_iters: conjugate-gradient iterations.
        backtrack_iters: line-search halvings tried before the step is rejected.
        backtrack_coeff: step shrink factor of the line search.
        value_lr: Adam learning rate of the value function.
        value_epochs: passes over the batch per update.
        value_minibatch_size: frames per value minibatch.
        fisher_fraction: share of the batch (drawn anew each update) on which the
            Fisher-vector products run; Schulman et al. use 10 %. The surrogate's
            gradient and the line search always use the whole batch.
        gamma, lmbda: GAE's discount and lambda.
        normalize_advantage: standardise advantages over the batch.
        action_key, reward_key, done_key, terminated_key, advantage_key, value_target_key:
            default to the value key's group (see the module docstring).
    """

    def __init__(
        self,
        actor: ProbabilisticActor,
        value: TensorDictModuleBase,
        *,
        max_kl: float = 0.01,
        damping: float = 0.1,
        cg_iters: int = 10,
        backtrack_iters: int = 10,
        backtrack_coeff: float = 0.5,
        value_lr: float = 1e-3,
        value_epochs: int = 5,
        value_minibatch_size: int = 4096,
        fisher_fraction: float = 1.0,
        gamma: float = 0.99,
        lmbda: float = 0.95,
        normalize_advantage: bool = True,
        action_key: NestedKey | None = None,
        reward_key: NestedKey | None = None,
        done_key: NestedKey | None = None,
        terminated_key: NestedKey | None = None,
        advantage_key: NestedKey | None = None,
        value_target_key: NestedKey | None = None,
    ):
        if max_kl <= 0:
            raise ValueError(f"max_kl: expected > 0, got {max_kl!r}")
        if not 0 < backtrack_coeff < 1:
            raise ValueError(f"backtrack_coeff: expected in (0, 1), got {backtrack_coeff!r}")
        self.actor = actor
        self.value = value
        self.max_kl = max_kl
        self.damping = damping
        self.cg_iters = cg_iters
        self.backtrack_iters = backtrack_iters
        self.backtrack_coeff = backtrack_coeff
        self.value_epochs = value_epochs
        if not 0 < fisher_fraction <= 1:
            raise ValueError(f"fisher_fraction: expected in (0, 1], got {fisher_fraction!r}")
        self.value_minibatch_size = value_minibatch_size
        self.fisher_fraction = fisher_fraction
        self.normalize_advantage = normalize_advantage

        self.value_key = value.out_keys[0]
        group = _prefix(self.value_key)

        def key(given, name):
            return given if given is not None else (*group, name) if group else name

        self.action_key = key(action_key, "action")
        self.reward_key = key(reward_key, "reward")
        self.done_key = key(done_key, "done")
        self.terminated_key = key(terminated_key, "terminated")
        self.advantage_key = key(advantage_key, "advantage")
        self.value_target_key = key(value_target_key, "value_target")

        # The values come from bootstrap_values (one pass, not GAE's two).
        self.gae = GAE(gamma=gamma, lmbda=lmbda, value_network=None, average_gae=False)
        self.gae.set_keys(
            value=self.value_key,
            reward=self.reward_key,
            done=self.done_key,
            terminated=self.terminated_key,
            advantage=self.advantage_key,
            value_target=self.value_target_key,
        )
        self.policy_params: list[torch.nn.Parameter] = [
            p for p in actor.parameters() if p.requires_grad
        ]
        self.value_optimizer = torch.optim.Adam(value.parameters(), lr=value_lr)

    # -- pieces -------------------------------------------------------------------------------
    def _fill_group_flags(self, batch: TensorDictBase) -> None:
        """Expand root ``done``/``terminated`` into the reward's group when missing there."""
        reward_shape = batch.get(("next", *_as_tuple(self.reward_key))).shape
        for key in (self.done_key, self.terminated_key):
            key = _as_tuple(key)
            if len(key) == 1 or ("next", *key) in batch.keys(True):
                continue
            flag = batch.get(("next", key[-1]))
            while flag.dim() < len(reward_shape):
                flag = flag.unsqueeze(-1)
            batch.set(("next", *key), flag.expand(reward_shape).clone())

    def _collected_dist(self, flat: TensorDictBase):
        """The distribution the batch was collected with, from the parameters the actor
        wrote into it (``logits``...); the actor's forward only when they are missing.

        On-policy, that is the actor as it is now, without a pass over the batch.
        """
        head = self.actor[-1]
        if all(key in flat.keys(True) for key in head.in_keys):
            return head.get_dist(flat)
        return self.actor.get_dist(flat)

    def _surrogate(
        self, batch: TensorDictBase, old_log_prob: torch.Tensor, advantage: torch.Tensor
    ):
        """Mean ``exp(log pi - log pi_old) * A`` and the current distribution."""
        dist = self.actor.get_dist(batch)
        log_prob = dist.log_prob(batch.get(self.action_key))
        return (torch.exp(log_prob - old_log_prob) * advantage).mean(), dist

    def _set_params(self, flat: torch.Tensor) -> None:
        # In place, so collectors holding these parameters see the new ones.
        with torch.no_grad():
            offset = 0
            for p in self.policy_params:
                p.copy_(flat[offset : offset + p.numel()].view_as(p))
                offset += p.numel()

    def _flat_grad(self, output: torch.Tensor, **kwargs) -> torch.Tensor:
        grads = torch.autograd.grad(output, self.policy_params, allow_unused=True, **kwargs)
        return torch.cat(
            [
                torch.zeros_like(p).reshape(-1) if g is None else g.reshape(-1)
                for g, p in zip(grads, self.policy_params)
            ]
        )

    # -- the update ---------------------------------------------------------------------------
    def update(self, batch: TensorDictBase) -> TensorDict:
        """One TRPO iteration on an on-policy batch.

        Args:
            batch: a collector's batch, ``[T]`` or ``[B, T]`` (time last), with the
                observations, ``action`` and the ``("next", ...)`` reward and done flags.
                GAE writes its advantage and value target into it. On-policy: the "old"
                policy is the one that collected the batch, rebuilt from the distribution
                parameters (logits) it wrote there, or by the actor's forward without them.

        Returns:
            Scalar logs: ``surrogate_before``, ``surrogate_after`` (at the accepted
            parameters), ``kl`` (mean ``KL(old || new)`` measured after the step),
            ``step_fraction`` (of the full natural step; 0 when rejected),
            ``expected_improvement`` (``g^T step`` of the full step), ``accepted``,
            ``value_loss`` (mean over the regression minibatches) and ``entropy``
            (of the policy before the step).
        """
        self._fill_group_flags(batch)
        with torch.no_grad():
            bootstrap_values(
                self.value, batch, done_key=self.done_key, terminated_key=self.terminated_key
            )
            self.gae(batch)
        flat = batch.reshape(-1)
        advantage = flat.get(self.advantage_key)
        if self.normalize_advantage:
            advantage = (advantage - advantage.mean()) / advantage.std().clamp_min(1e-8)

        with torch.no_grad():
            old_dist = self._collected_dist(flat)
            old_log_prob = old_dist.log_prob(flat.get(self.action_key))
            entropy = old_dist.entropy().mean()
        # One value per log-prob: groups add dims (e.g. [M, 1] log-probs, [M, 1, 1] values).
        advantage = advantage.reshape(old_log_prob.shape)

        surrogate, _ = self._surrogate(flat, old_log_prob, advantage)
        g = self._flat_grad(surrogate)

        # The Fisher (Hessian of the mean KL at the old policy) on a subsample.
        sub = flat
        m = max(1, round(self.fisher_fraction * flat.shape[0]))
        if m < flat.shape[0]:
            sub = flat[torch.randperm(flat.shape[0], device=flat.device)[:m]]
        with torch.no_grad():
            sub_old = self.actor.get_dist(sub)
        grad_kl = self._flat_grad(mean_kl(sub_old, self.actor.get_dist(sub)), create_graph=True)

        def fisher_vector(v: torch.Tensor) -> torch.Tensor:
            return self._flat_grad(grad_kl @ v, retain_graph=True) + self.damping * v

        step_dir = conjugate_gradient(fisher_vector, g, self.cg_iters)
        shs = step_dir @ fisher_vector(step_dir)
        full_step = torch.sqrt(2 * self.max_kl / shs.clamp_min(1e-12)) * step_dir
        expected = g @ full_step

        old_params = parameters_to_vector(self.policy_params).detach().clone()
        before = surrogate.detach()
        fraction, accepted = 0.0, False
        after, measured_kl = before, torch.zeros(())
        with torch.no_grad():
            for i in range(self.backtrack_iters):
                fraction = self.backtrack_coeff**i
                self._set_params(old_params + fraction * full_step)
                # One forward per candidate: it gives both the surrogate and the KL.
                new_surrogate, new_dist = self._surrogate(flat, old_log_prob, advantage)
                new_kl = mean_kl(old_dist, new_dist)
                if (
                    bool(torch.isfinite(new_surrogate))
                    and new_kl <= self.max_kl
                    and new_surrogate > before
                ):
                    accepted, after, measured_kl = True, new_surrogate, new_kl
                    break
            if not accepted:
                fraction = 0.0
                self._set_params(old_params)

        value_loss = self._fit_value(flat)
        return TensorDict(
            {
                "surrogate_before": before,
                "surrogate_after": after,
                "kl": measured_kl,
                "step_fraction": torch.tensor(fraction),
                "expected_improvement": expected.detach(),
                "accepted": torch.tensor(accepted),
                "value_loss": value_loss,
                "entropy": entropy,
            },
            batch_size=[],
        )

    def _fit_value(self, flat: TensorDictBase) -> torch.Tensor:
        """Adam regression of the value on the GAE targets: ``value_epochs`` shuffled passes
        in minibatches of ``value_minibatch_size``. Returns the mean minibatch MSE."""
        target = flat.get(self.value_target_key).detach()
        losses = []
        for _ in range(self.value_epochs):
            perm = torch.randperm(flat.shape[0], device=flat.device)
            for idx in perm.split(self.value_minibatch_size):
                prediction = self.value(flat[idx]).get(self.value_key)
                loss = torch.nn.functional.mse_loss(prediction, target[idx])
                self.value_optimizer.zero_grad()
                loss.backward()
                self.value_optimizer.step()
                losses.append(loss.detach())
        return torch.stack(losses).mean() if losses else torch.tensor(float("nan"))
