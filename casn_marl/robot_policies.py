"""The robot's policies, for evaluation and rendering: CrowdNav's ORCA robot, trained
checkpoints (``policy.pt``) and the pretrained ones shipped with the package.

A ``policy.pt`` is written as a checkpoint is (:mod:`casn_marl.checkpoint`): a checksum
header, then ``torch.save``'s archive, read with ``weights_only``. Loading one checks, in
order: its size (:data:`MAX_POLICY_BYTES`), its checksum, that its archive cannot expand,
its entries, the run record (validated as a trainer file is, and its world as the
evaluation will build it), then the weights (their shapes, all finite; a TRPO or PPO
run's file also holds its critic, ``critic_state_dict``, checked when a lookahead plays
it: :func:`resolve_policy`). The rule for files
without the checksum header, written before policy files carried one: only the shipped
pretrained policies load so (their SHA-256 is :data:`SHIPPED_POLICY_SHA256`); any other
such file is refused, and :func:`seal_policy_file` re-writes one you trust with a header.

The workers' policies are :mod:`casn_marl.humans`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import torch
from tensordict import TensorDict

from .checkpoint import CheckpointError, is_sealed, load_payload, save_checkpoint, unseal
from .humans.policies import RADIUS_INFLATION, orca_agents

__all__ = [
    "ORCARobot",
    "PRETRAINED_DIR",
    "policy_file",
    "resolve_policy",
    "observation_td",
    "RobotPolicy",
    "save_policy",
    "load_policy",
    "seal_policy_file",
    "SHIPPED_POLICY_SHA256",
    "MAX_POLICY_BYTES",
]

#: ``policy.pt`` learners: the lookahead's value network ("value"; "sarl" in files from
#: before the rename), a Q actor ("dqn") or a categorical actor ("ppo", "trpo").
_LEARNERS = ("value", "sarl", "dqn", "ppo", "trpo")

#: Where the shipped pretrained policies live (``pretrained:<algo>``).
PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"

#: SHA-256 of each shipped pretrained file. They predate checksummed policy files: a file
#: without the checksum header loads only when its bytes are one of these.
SHIPPED_POLICY_SHA256 = {
    "casn-20.pt": "0fd797fb1b1db77f70d2483367761241e5c27465aaa621b48d854aca468311ee",
    "casn-dqn.pt": "469c25ac478ecab39430263ef28140a6f83bd3766eaec63a64a20092aa073d4e",
    "casn-trpo.pt": "71237333fa4ea10bb7affd357606af245f6a806110ddfcccb917796d35c72511",
    "dqn.pt": "0c1aa8b288ab207d1733e2de2764e025e70e568b60d413bf041d9179503a7748",
    "sarl.pt": "4eab93e2394b3ac0ab9fdb9fa27ed371771693d6f7aefe95e4d0e98fd03dcf8b",
}

#: The largest policy file read, in bytes (the networks' weights take under 1 MB).
MAX_POLICY_BYTES = 64 << 20


def observation_td(world) -> TensorDict:
    """The world's robot observation in the TorchRL layout (agent dim of 1)."""
    obs = world.robot_observation()
    return TensorDict(
        {"robot": {"observation": {k: v[:, None] for k, v in obs.items()}}},
        batch_size=[world.batch_size],
        device=world.device,
    )


class RobotPolicy:
    """A robot policy usable by :func:`~casn_marl.evaluation.evaluate`: ``act(world)``.

    Attributes:
        name: for tables.
        robot_action: the world's ``robot_action`` it needs ("discrete" or "continuous").
        observe_worker_type: whether it reads the worker type columns.
        action_frame: the world's ``action_frame`` its action indices mean.
        static_in_activity: whether it was trained among in-activity workers that stand
            still (then it is tested among them too).
        action_mask: whether it acts among its safe actions (a run with
            ``robot_action_mask``): its world must give the robot ``action_mask``.
        world: the other :class:`~casn_marl.config.CrowdConfig` fields its run set
            (``[env.world]``: a larger circle, another time limit...), so that it is
            tested in the world it was trained in.
    """

    def __init__(
        self,
        name,
        fn,
        robot_action="discrete",
        observe_worker_type=True,
        action_frame="world",
        static_in_activity=False,
        world=None,
        action_mask=False,
    ):
        self.name, self.fn = name, fn
        self.robot_action = robot_action
        self.observe_worker_type = observe_worker_type
        self.action_frame = action_frame
        self.static_in_activity = static_in_activity
        self.action_mask = bool(action_mask)
        # The evaluation sets the crowd's size and policy itself.
        self.world = {
            k: v
            for k, v in (world or {}).items()
            if k not in ("n_humans", "max_humans", "human_policy")
        }

    @torch.no_grad()
    def __call__(self, world):
        return self.fn(world)

    def world_config(self) -> dict:
        """The config overrides a world must have for this policy."""
        return {
            "robot_action": self.robot_action,
            "observe_worker_type": self.observe_worker_type,
            "action_frame": self.action_frame,
            "static_in_activity": self.static_in_activity,
            "robot_action_mask": self.action_mask,
        }

    def trained_world(self) -> dict:
        """:meth:`world_config` on top of the rest of the world its run set
        (:attr:`world`): the world it is evaluated and rendered in."""
        return {**self.world, **self.world_config()}


class ORCARobot:
    """CrowdNav's ORCA robot: velocities ``[B, 2]`` from one batched ORCA call with the
    robot as slot N.

    The baseline runs ORCA towards its goal among workers that do not see it (CrowdNav's
    test setting, safety space 0), so it gets hit. It sees every active worker and any
    moving equipment with their current velocities, and a site's obstacles; its preferred
    velocity points to the goal capped at unit length (CrowdNav's ORCA policy). Use with
    ``robot_action="continuous"`` and holonomic kinematics.

    Args:
        safety_space: added to every agent's ORCA radius, the robot's and each worker's,
            as CrowdNav's ``policy/orca.py`` does (it tests with 0; its imitation
            demonstrations use 0.15, so the robot keeps about 0.3 m more clearance).
    """

    def __init__(self, safety_space: float = 0.0):
        self.safety_space = safety_space

    def __call__(self, world) -> torch.Tensor:
        from .orca import orca_velocities

        cfg = world.config
        to_goal = world.robot_goal - world.robot_position
        dist = torch.linalg.vector_norm(to_goal, dim=-1, keepdim=True)
        pref = torch.where(dist > 1, to_goal / dist.clamp_min(1e-12), to_goal)
        # The agents the workers' ORCA sees (workers, then any moving equipment; never a
        # second copy of the robot), then the robot as the last slot: only its row of the
        # answer is used, and the others' preferred velocities do not enter it.
        seen = replace(world.crowd_state(), robot_visible=False)
        pos, vel, _, radius, speed, active = orca_agents(seen)
        pos = torch.cat([pos, world.robot_position[:, None]], dim=1)
        vel = torch.cat([vel, world.robot_velocity[:, None]], dim=1)
        prefs = torch.cat([torch.zeros_like(vel[:, :-1]), pref[:, None]], dim=1)
        radius = torch.cat([radius, world.robot_radius[:, None]], dim=1)
        radius = radius + (RADIUS_INFLATION + self.safety_space)
        speed = torch.cat([speed, world.robot_v_pref[:, None]], dim=1)
        # The robot's own row: ``active[:, :1]`` would be empty in a world of 0 slots.
        robot_row = torch.ones(active.shape[0], 1, dtype=active.dtype, device=active.device)
        active = torch.cat([active, robot_row], dim=1)
        v = orca_velocities(
            pos,
            vel,
            prefs,
            radius,
            speed,
            active,
            time_step=cfg.time_step,
            neighbor_dist=cfg.neighbor_dist,
            max_neighbors=cfg.max_neighbors,
            time_horizon=cfg.time_horizon,
            # On a site the robot avoids each env's obstacles, RVO2's way, as the workers do.
            obstacles=None if world.obstacles is None else world.obstacles.orca,
        )
        return v[:, -1]


def policy_file(spec: str) -> Path:
    """The ``policy.pt`` that a run directory, a ``policy.pt`` path or
    ``"pretrained:<algo>"`` names; a ValueError naming ``spec`` if there is none."""
    if spec.startswith("pretrained:"):
        name = spec.split(":", 1)[1]
        path = PRETRAINED_DIR / f"{name}.pt"
        if not path.exists():
            available = sorted(p.stem for p in PRETRAINED_DIR.glob("*.pt"))
            raise ValueError(f"policy: no pretrained {name!r}; shipped: {available}")
    else:
        path = Path(spec)
        if path.is_dir():
            path = path / "policy.pt"
        if not path.exists():
            raise ValueError(
                f"policy: {spec!r} is not 'orca', 'pretrained:NAME', a run "
                "directory or a policy.pt file"
            )
    return path


def resolve_policy(spec: str, play: str | None = None) -> RobotPolicy:
    """``"orca"``, a run directory, a ``policy.pt`` path, or ``"pretrained:<algo>"``.

    ``play``: how an actor-critic policy (TRPO, PPO) acts: ``"actor"`` (its mode) or
    ``"lookahead"`` (:func:`~casn_marl.algorithms.critic_lookahead.critic_lookahead`,
    on the critic its file holds, with the run's ``eval.lookahead_prior``); None: the
    run's ``eval.play`` (``"actor"`` for files from before it).
    """
    if spec == "orca":
        if play not in (None, "actor"):
            raise ValueError(f"policy: 'orca' has no critic; play={play!r} needs one")
        return RobotPolicy("ORCA", ORCARobot(0.0), robot_action="continuous")
    path = policy_file(spec)
    actor, meta = load_policy(path)
    actor.eval()
    masked = _masked(meta)  # read once: the record is JSON
    play, prior = _play(spec, meta, play)
    name = meta["algo"].upper()
    if play == "lookahead":
        from .algorithms.critic_lookahead import critic_lookahead

        critic = _policy_critic(path, meta)
        critic.eval()
        gamma = float(_run_record(meta).get("gamma", 0.9))
        name += " (lookahead)"

        def act(world):
            _check_masked(spec, masked, world)
            r = critic_lookahead(world, actor, critic, gamma, prior)
            return r.action, r.worker_velocity
    elif meta["learner"] in ("value", "sarl"):
        from .algorithms.sarl import TERMINAL_SCORES, CompiledValue, sarl_lookahead

        loss = _run_record(meta).get("loss")
        loss = loss if isinstance(loss, dict) else {}
        terminal_scores = loss.get("lookahead_terminal", "bootstrap")
        if terminal_scores not in TERMINAL_SCORES:
            raise ValueError(
                f"policy: {spec!r} records loss.lookahead_terminal = {terminal_scores!r}; "
                f"expected one of {TERMINAL_SCORES}"
            )

        # A run that trained with the compiled scoring is evaluated with it too.
        scorer = CompiledValue(actor) if loss.get("compile_lookahead") is True else actor

        def act(world):
            r = sarl_lookahead(world, scorer, terminal_scores=terminal_scores)
            return r.action, r.worker_velocity
    else:
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        def act(world):
            _check_masked(spec, masked, world)
            with set_exploration_type(ExplorationType.DETERMINISTIC):  # greedy / mode
                return actor(observation_td(world)).get(("robot", "action"))[:, 0]

    # Checkpoints from before action_frame existed used CrowdNav's world frame.
    frame = meta.get("action_frame", "world")
    return RobotPolicy(
        name,
        act,
        "discrete",
        meta["observe_worker_type"],
        frame,
        bool(meta.get("static_in_activity", False)),  # absent from earlier policy files
        {"discomfort_factor": _discomfort_factor(meta), **_run_world(meta)},
        action_mask=masked,
    )


def _check_masked(spec: str, masked: bool, world) -> None:
    """A policy that acts among its safe actions refuses a world without the mask."""
    if masked and not world.config.robot_action_mask:
        raise ValueError(
            f"policy: {spec!r} acts among its safe actions: its world needs "
            "robot_action_mask=True (policy.world_config() has it)"
        )


def _play(spec: str, meta: dict, play: str | None) -> tuple[str, float]:
    """``(play, prior)``: ``play`` or the run's ``eval.play``, and its
    ``eval.lookahead_prior``; a ValueError naming ``spec`` for an unknown play or a
    lookahead asked of a file without a critic."""
    from .algorithms.critic_lookahead import DEFAULT_LOOKAHEAD_PRIOR, PLAYS

    record = _run_record(meta).get("eval")
    record = record if isinstance(record, dict) else {}
    play = record.get("play", "actor") if play is None else play
    if play not in PLAYS:
        raise ValueError(f"policy: play: unknown {play!r}; choose one of {PLAYS}")
    if play == "lookahead" and "critic_state_dict" not in meta:
        raise ValueError(
            f"policy: {spec!r} holds no critic (a {meta['learner']} policy, or a file "
            "from before critics were saved): play='lookahead' needs one; use 'actor'"
        )
    return play, float(record.get("lookahead_prior", DEFAULT_LOOKAHEAD_PRIOR))


def _run_record(meta: dict) -> dict:
    """The run configuration a policy file records (``{}`` when it records none)."""
    try:
        run = json.loads(meta.get("run") or "{}")
    except (TypeError, ValueError):
        return {}
    return run if isinstance(run, dict) else {}


def _run_world(meta: dict) -> dict:
    """``env.world`` of the run a policy file records (``{}`` when it records none)."""
    world = _run_record(meta).get("env", {}).get("world", {})
    return dict(world) if isinstance(world, dict) else {}


def _masked(meta: dict) -> bool:
    """Whether the run a policy file records acted among its safe actions
    (``env.world.robot_action_mask``)."""
    return _run_world(meta).get("robot_action_mask") is True


def _discomfort_factor(meta: dict):
    """The discomfort factor of the world a policy is tested in (the lookahead learners'
    one-step reward reads it). Files from before it was recorded were tested with
    CrowdNav's 0.5 for every type, whatever they trained with: their published rows keep
    it."""
    factor = meta.get("discomfort_factor", 0.5)
    return tuple(factor) if isinstance(factor, list | tuple) else factor


def save_policy(path: Path, cfg, env, actor, critic=None) -> Path:
    """The greedy policy's weights plus how to rebuild it, written as a checkpoint is
    (atomic, checksummed, loads with ``weights_only``).

    Args:
        path: the file to write.
        cfg: the run's :class:`~casn_marl.training.base.TrainConfig`.
        env: the training env (its observation layout and action frame).
        actor: the trained module (see :func:`load_policy`).
        critic: an actor-critic run's value module, kept for ``play = "lookahead"``
            (:func:`resolve_policy`), or None.
    """
    blob = {
        "format": 1,
        "algo": cfg.algo,
        "learner": cfg.learner,
        "observe_worker_type": bool(env.config.observe_worker_type),
        "action_frame": env.config.action_frame,
        "static_in_activity": bool(env.config.static_in_activity),
        "discomfort_factor": [float(f) for f in env.config.discomfort_factor],
        "state_dict": actor.state_dict(),
        "run": json.dumps(cfg.to_dict()),
    }
    if critic is not None:
        blob["critic_state_dict"] = critic.state_dict()
    return save_checkpoint(path, blob)


def load_policy(path: str | Path):
    """Rebuild a saved greedy policy; returns ``(actor, meta)``.

    The actor maps a TensorDict with ``("robot", "observation", ...)`` to
    ``("robot", "action")`` (the value network of the lookahead learner writes
    ``("robot", "state_value")``). See the module's docstring for what is checked.

    Raises:
        ValueError: one line naming the file, for a missing, oversized, truncated,
            corrupted or foreign file, one without a checksum that is not a shipped
            policy, an unknown learner, a bad run record, or weights that do not fit the
            network or are not finite.
    """
    path = Path(path)
    data = _policy_bytes(path)
    if is_sealed(data):
        blob = _policy_blob(path, lambda: load_payload(unseal(data)))
        _check_run_record(path, blob)
    elif hashlib.sha256(data).hexdigest() in SHIPPED_POLICY_SHA256.values():
        blob = _policy_blob(path, lambda: load_payload(data))  # ours, byte for byte
    else:
        raise ValueError(
            f"policy: {path}: not a casn-marl policy file (no checksum header, and not a "
            "shipped policy; seal_policy_file re-writes an older policy.pt you trust)"
        )
    return _policy_actor(path, blob), blob


def seal_policy_file(path: str | Path, out: str | Path | None = None) -> Path:
    """Re-write a ``policy.pt`` written before policy files carried a checksum (by an
    earlier casn-marl) with its header, to ``out`` (default: in place), once it passes
    every check :func:`load_policy` makes. Run it only on a file you trust: the checksum
    then vouches for these bytes.

    Returns:
        The sealed file's path.
    """
    path = Path(path)
    data = _policy_bytes(path)
    blob = _policy_blob(path, lambda: load_payload(unseal(data) if is_sealed(data) else data))
    _check_run_record(path, blob)
    _policy_actor(path, blob)
    return save_checkpoint(path if out is None else out, blob)


def _policy_bytes(path: Path) -> bytes:
    """The file's bytes, once it is known to be a regular file of a policy's size."""
    if not path.exists():
        raise ValueError(f"policy: {path}: no such file")
    if not path.is_file():  # a FIFO or a device would block or never end
        raise ValueError(f"policy: {path}: not a regular file")
    size = path.stat().st_size
    if size > MAX_POLICY_BYTES:
        raise ValueError(
            f"policy: {path}: not a casn-marl policy file ({size} bytes; policy files "
            f"hold at most {MAX_POLICY_BYTES})"
        )
    return path.read_bytes()


def _policy_blob(path: Path, read) -> dict:
    """``read()``'s dict, with the entries :func:`load_policy` reads checked."""
    try:
        blob = read()
    except CheckpointError as exc:  # checksum, archive and weights_only refusals
        raise ValueError(f"policy: {path}: not a casn-marl policy file ({exc})") from None
    if not isinstance(blob, dict) or not {"learner", "state_dict", "algo"} <= set(blob):
        raise ValueError(f"policy: {path}: not a casn-marl policy file (missing entries)")
    if blob["learner"] not in _LEARNERS:
        raise ValueError(
            f"policy: {path}: unknown learner {blob['learner']!r}; expected one of {list(_LEARNERS)}"
        )
    if not isinstance(blob["algo"], str) or not blob["algo"]:
        raise ValueError(f"policy: {path}: algo: expected a name, got {blob['algo']!r}")
    for key in ("observe_worker_type", "static_in_activity"):
        if not isinstance(blob.get(key, False), bool):
            raise ValueError(f"policy: {path}: {key}: expected true or false, got {blob[key]!r}")
    if blob.get("action_frame", "world") not in ("world", "goal"):
        raise ValueError(
            f"policy: {path}: action_frame: expected 'world' or 'goal', got {blob['action_frame']!r}"
        )
    for key in ("state_dict", "critic_state_dict"):
        state = blob.get(key, {})
        if not isinstance(state, dict) or not all(
            isinstance(v, torch.Tensor) for v in state.values()
        ):
            raise ValueError(f"policy: {path}: {key}: expected a table of tensors")
    return blob


def _check_run_record(path: Path, blob: dict) -> None:
    """The run record (``"run"``, the trainer's configuration as JSON) validated as a
    trainer file is, and the world it asks for (:meth:`RobotPolicy.trained_world`) as the
    evaluation builds it. Its ``collector`` table is not read: an evaluation collects
    nothing, and joins no cluster."""
    from .config import CrowdConfig
    from .training.loading import config_from_dict

    raw = blob.get("run")
    if raw is None:  # files written before the record
        return
    try:
        run = json.loads(raw) if isinstance(raw, str) else None
    except ValueError:
        run = None
    if not isinstance(run, dict):
        raise ValueError(f"policy: {path}: run: expected a JSON table of the run's configuration")
    source = f"policy: {path}: run"
    try:
        cfg = config_from_dict({k: v for k, v in run.items() if k != "collector"}, source)
    except (TypeError, AttributeError) as exc:
        raise ValueError(f"{source}: not a trainer configuration ({exc})") from None
    learner = "value" if blob["learner"] == "sarl" else blob["learner"]
    if cfg.learner != learner:
        raise ValueError(
            f"{source}: learner: {cfg.learner!r}, but the file holds a {learner!r} network"
        )
    world = RobotPolicy(
        blob["algo"],
        None,
        observe_worker_type=blob.get("observe_worker_type", True),
        action_frame=blob.get("action_frame", "world"),
        static_in_activity=blob.get("static_in_activity", False),
        world=cfg.env.world,
        action_mask=_masked(blob),
    ).trained_world()
    try:
        CrowdConfig.from_kwargs(**world)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{source}: env.world: {exc}") from None


def _policy_actor(path: Path, blob: dict):
    """The network ``blob`` describes, its weights loaded and checked finite."""
    from torchrl.data import Categorical, Composite

    from .models import make_categorical_actor, make_qvalue_actor, make_value_module
    from .world import worker_row_dim

    spec = Composite(robot=Composite(action=Categorical(81, shape=(1,)), shape=(1,)))
    k = worker_row_dim(bool(blob.get("observe_worker_type", True)))
    mask = _masked(blob)  # a run in a world with robot_action_mask: its safe actions
    if blob["learner"] == "dqn":
        actor = make_qvalue_actor(spec, worker_dim=k, action_mask=mask)
    elif blob["learner"] in ("value", "sarl"):
        actor = make_value_module(worker_dim=k)
    else:
        actor = make_categorical_actor(spec, worker_dim=k, action_mask=mask)
    _load_weights(path, actor, blob, "state_dict", f"the {blob['learner']} network")
    return actor


def _policy_critic(path: Path, blob: dict):
    """The critic ``blob`` holds (an actor-critic run's value module), loaded and checked."""
    from .models import make_value_module
    from .world import worker_row_dim

    critic = make_value_module(
        worker_dim=worker_row_dim(bool(blob.get("observe_worker_type", True)))
    )
    _load_weights(path, critic, blob, "critic_state_dict", "the critic")
    return critic


def _load_weights(path: Path, module, blob: dict, key: str, what: str) -> None:
    """``blob[key]`` into ``module``; a ValueError naming ``path`` if they do not fit or
    are not finite."""
    try:
        module.load_state_dict(blob[key])
    except (RuntimeError, KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"policy: {path}: weights do not fit {what}") from exc
    if not all(torch.isfinite(v).all() for v in blob[key].values() if v.is_floating_point()):
        raise ValueError(f"policy: {path}: the weights hold NaN or inf")
