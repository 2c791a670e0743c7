"""Imitation warm start from ORCA demonstrations, as CrowdNav trains before RL.

The robot runs ORCA with a safety space (CrowdNav: 0.15 m, since the workers do not see
it), its velocity snapped to the nearest of the 81 discrete actions, through the training
env itself so the demonstrations have exactly the collected TensorDicts' layout. Each
transition gets its Monte-Carlo return ``sum gamma^(t dt v_pref) r`` (CrowdNav's
imitation value target). The learners then clone it: the Q head with DQfD's large-margin
loss plus a regression of the demonstrated action's value to that return; the policy
head of TRPO and PPO with cross-entropy; the value heads by regression.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from ..models import network_keys
from ..robot_policies import ORCARobot
from ..seeds import DEMONSTRATION_STREAM
from .base import episode_seed_base, step_discount

__all__ = [
    "ORCADemonstrator",
    "demonstrations_for",
    "warm_start_policy",
    "collect_demonstrations",
    "monte_carlo_returns",
    "fit",
    "pretrain_q",
    "pretrain_policy_value",
    "pretrain_value",
]


class ORCADemonstrator(TensorDictModuleBase):
    """A TensorDict policy that reads the env's world and writes ORCA's nearest action."""

    def __init__(self, env, safety_space: float = 0.15):
        super().__init__()
        self.env = env
        self.orca = ORCARobot(safety_space)
        self.in_keys = []
        self.out_keys = [("robot", "action")]

    def forward(self, tensordict):
        world = self.env.world
        v = self.orca(world)  # [B, 2]
        table, _ = world.candidate_actions()  # [B, 81, 2] world velocities
        action = torch.cdist(v[:, None], table)[:, 0].argmin(dim=-1)
        tensordict.set(("robot", "action"), action[:, None].to(torch.int64))
        return tensordict


def monte_carlo_returns(reward: torch.Tensor, done: torch.Tensor, gamma: float) -> torch.Tensor:
    """Discounted reward-to-go ``[B, T]`` of trajectories that reset on ``done [B, T]``.

    The tail of an unfinished trajectory is cut (it contributes what it has).
    """
    out = torch.zeros_like(reward)
    running = torch.zeros_like(reward[:, 0])
    for t in range(reward.shape[1] - 1, -1, -1):  # a time loop: each step needs the next
        running = reward[:, t] + gamma * running * (~done[:, t]).to(reward.dtype)
        out[:, t] = running
    return out


@torch.no_grad()
def collect_demonstrations(
    env,
    episodes: int,
    gamma: float,
    safety_space: float = 0.15,
    max_steps: int | None = None,
    success_only: bool = False,
) -> TensorDict:
    """Roll exactly ``episodes`` ORCA demonstrations in ``env``: each env's first episode of
    each rollout, over as many rollouts as it takes.

    Returns:
        Flat transitions ``[M]`` in the env's layout, with ``("robot", "mc_return")``
        ``[M, 1, 1]``, from those episodes (the successful ones with ``success_only``).
    """
    demonstrator = ORCADemonstrator(env, safety_space)
    steps = max_steps or env.config.max_steps
    chunks, finished = [], 0
    while finished < episodes:
        # steps + 1: every env finishes its first episode (a timeout at the latest).
        traj = env.rollout(steps + 1, demonstrator, break_when_any_done=False)  # [B, T]
        done = traj["next", "done"][..., 0]
        reward = traj["next", "robot", "reward"][..., 0, 0]
        traj.set(("robot", "mc_return"), monte_carlo_returns(reward, done, gamma)[..., None, None])
        # Each env's first episode: the steps up to and including its first done, in the
        # first ``episodes - finished`` envs.
        keep = (done.cumsum(1) - done.long()) == 0
        ended = done.any(1)
        take = ended & (ended.cumsum(0) <= episodes - finished)
        keep &= take[:, None]
        if success_only:
            first_done = done.long().argmax(1)
            success = traj["next", "robot", "episode", "success"][..., 0]
            keep &= success.gather(1, first_done[:, None])
        chunks.append(
            traj[keep].select(
                ("robot", "observation"),
                ("robot", "action"),
                ("robot", "mc_return"),
                ("next", "done"),
                ("next", "robot", "episode", "success"),
            )
        )
        finished += int(take.sum())
    return torch.cat(chunks)


def demonstrations_for(cfg) -> TensorDict:
    """The warm start's demonstrations for a run: its env, on seeds of their own.

    Args:
        cfg: the :class:`~casn_marl.training.base.TrainConfig` (``cfg.imitation``);
            the Monte-Carlo returns use the per-step discount of the env's world.
    """
    from .envs import make_env

    im = cfg.imitation
    seed = episode_seed_base(cfg.seed, DEMONSTRATION_STREAM)
    demo_env = make_env(cfg, num_envs=min(1024, im.episodes), seed=seed)
    gamma = step_discount(cfg.gamma, demo_env.config)
    return collect_demonstrations(
        demo_env, im.episodes, gamma, im.safety_space, success_only=im.success_only
    )


def warm_start_policy(cfg, actor, value) -> list[float]:
    """CrowdNav's imitation phase for a policy learner (PPO, TRPO): ORCA demonstrations
    cloned into the actor, their Monte-Carlo returns into the value network. The gradients
    the cloning leaves behind are cleared, so the learner's first step does not add them."""
    im = cfg.imitation
    history = pretrain_policy_value(
        actor,
        value if im.fit_value else None,
        demonstrations_for(cfg),
        epochs=im.epochs,
        lr=im.lr,
        batch_size=im.batch_size,
        seed=cfg.seed,
    )
    for p in (*actor.parameters(), *value.parameters()):
        p.grad = None
    return history


def fit(
    modules,
    demos: TensorDict,
    loss_fn,
    *,
    epochs: int = 50,
    lr: float = 0.01,
    batch_size: int = 100,
    seed: int = 0,
    optimizer: str = "adam",
) -> list[float]:
    """Behaviour cloning: minimise ``loss_fn(batch)`` over shuffled minibatches of ``demos``.

    Args:
        modules: the modules trained (their parameters that require grad).
        demos: flat demonstrations ``[M]`` (:func:`collect_demonstrations`).
        loss_fn: ``batch [m] -> scalar loss``.
        epochs, lr, batch_size: passes over ``demos``, the rate and the minibatch.
        seed: of the shuffling generator (not the global RNG).
        optimizer: ``"adam"``, or ``"sgd"`` (momentum 0.9, CrowdNav's ``Trainer``).

    Returns:
        The mean loss of each epoch.
    """
    params = [p for m in modules for p in m.parameters() if p.requires_grad]
    if optimizer == "sgd":
        optim = torch.optim.SGD(params, lr=lr, momentum=0.9)
    else:
        optim = torch.optim.Adam(params, lr=lr)
    g = torch.Generator().manual_seed(seed)
    n, history = demos.shape[0], []
    for _ in range(epochs):
        total = 0.0
        for idx in torch.randperm(n, generator=g).split(batch_size):
            loss = loss_fn(demos[idx])
            optim.zero_grad()
            loss.backward()
            optim.step()
            total += float(loss.detach()) * len(idx)
        history.append(total / max(1, n))
    return history


def pretrain_q(actor, demos: TensorDict, *, margin: float = 0.8, **settings) -> list[float]:
    """Clone the demonstrations into a Q-actor: DQfD's large-margin loss (``margin``) plus
    a smooth-L1 regression of the demonstrated action's value to its return; Adam.

    Args:
        actor: the Q-value actor (writes ``("robot", "action_value")`` ``[m, 1, 81]``).
        demos: from :func:`collect_demonstrations`.
        settings: :func:`fit`'s ``epochs``, ``lr``, ``batch_size`` and ``seed``.

    Returns:
        The mean loss of each epoch.
    """

    def loss_fn(batch):
        # Read the labels first: the actor writes its own greedy action in place.
        a = batch.get(("robot", "action"))[:, 0]
        target = batch.get(("robot", "mc_return"))[:, 0, 0]
        q = actor(batch.select(("robot", "observation"))).get(("robot", "action_value"))[:, 0]
        q_demo = q.gather(1, a[:, None])[:, 0]
        bonus = torch.full_like(q, margin).scatter(1, a[:, None], 0.0)
        margin_loss = (q + bonus).max(dim=1).values.sub(q_demo).mean()
        return margin_loss + torch.nn.functional.smooth_l1_loss(q_demo, target)

    history = fit([actor], demos, loss_fn, **settings)
    for p in actor.parameters():  # leave no gradient for the RL optimiser to add
        p.grad = None
    return history


def pretrain_policy_value(actor, value, demos: TensorDict, **settings) -> list[float]:
    """Clone the demonstrations into a categorical actor (cross-entropy) and fit the value
    module (None: leave it to RL) to the Monte-Carlo returns (MSE); Adam, with
    :func:`fit`'s ``settings`` (``epochs``, ``lr``, ``batch_size``, ``seed``)."""

    def loss_fn(batch):
        a = batch.get(("robot", "action"))
        obs = batch.select(("robot", "observation"))
        log_prob = actor.get_dist(obs).log_prob(a)
        # A masked actor (robot_action_mask) gives a demonstration's colliding action
        # -inf: clone the others.
        cloned = log_prob.isfinite()
        loss = -torch.where(cloned, log_prob, 0.0).sum() / cloned.sum().clamp(min=1)
        if value is not None:
            v = value(obs).get(("robot", "state_value"))
            target = batch.get(("robot", "mc_return"))
            loss = loss + torch.nn.functional.mse_loss(v, target.reshape(v.shape))
        return loss

    modules = [actor] if value is None else [actor, value]
    return fit(modules, demos, loss_fn, **settings)


def pretrain_value(value: TensorDictModuleBase, demos: TensorDict, **settings) -> list[float]:
    """CrowdNav's imitation phase of the value learner: regress V to the demonstrations'
    Monte-Carlo returns (MSE, SGD with momentum 0.9 as CrowdNav's ``Trainer``).

    Args:
        value: the value module (writes ``("robot", "state_value")`` ``[m, 1, 1]``).
        demos: :func:`collect_demonstrations` output ``[M]``
            (``("robot", "observation")`` and ``("robot", "mc_return")`` ``[M, 1, 1]``).
        settings: :func:`fit`'s ``epochs``, ``lr``, ``batch_size`` (CrowdNav: 50, 0.01,
            100) and ``seed``.

    Returns:
        The mean loss of each epoch.
    """
    obs_keys = network_keys()  # the obstacle rows where observed

    def loss_fn(batch):
        target = batch.get(("robot", "mc_return"))
        v = value(batch.select(*obs_keys, strict=False)).get(("robot", "state_value"))
        return torch.nn.functional.mse_loss(v, target.reshape(v.shape))

    return fit([value], demos, loss_fn, optimizer="sgd", **settings)
