"""The pieces every training loop uses: run directory, env, collector, logger, episode log.

Each learner's ``train(cfg, out)`` calls these in the same order, top to bottom:

```text
run = RunDir.create(out, cfg) | RunDir.open(out)   # refuses to mix two runs
env = make_env(cfg)                                 # CASNEnv, curriculum included
...                                                 # networks, loss, optimiser
state = run.load()  (resume)                        # checkpoint into the modules
collector, logger, log, batches = start_collection(...)  # single, multi or ray
for batch in collector:
    stats = log.add(batch); advance_curriculum(env, collector, batch)
    ...update...
    run.save(state | collection_state(collector)) every cfg.checkpoint_every batches
    if log.done(cfg): break
run.finish(...)
```
"""

from __future__ import annotations

import copy
import csv
import json
import logging
import sys
import time
from pathlib import Path

import torch

from ..checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from ..curriculum import DensityCurriculum, EpisodeWindow
from ..metrics import EPISODE_KEYS
from ..shipped import shipped_file
from .config import TrainConfig, config_from_dict, episode_seed_base

__all__ = [
    "RunDir",
    "EpisodeLog",
    "make_env",
    "load_curriculum",
    "make_collector",
    "join_ray_cluster",
    "make_logger",
    "advance_curriculum",
    "start_collection",
    "collection_state",
    "WorkerEnv",
    "log_scalars",
]


# -- the run directory ------------------------------------------------------------------------
class RunDir:
    """A run directory: ``config.json``, ``episodes.csv``, ``logs/``, ``checkpoint.pt``,
    ``policy.pt``.

    Use :meth:`create` for a new run (it refuses a directory that already holds one) and
    :meth:`open` to resume (it reads the configuration from the checkpoint).
    """

    CHECKPOINT = "checkpoint.pt"

    def __init__(self, path: Path):
        self.path = Path(path)

    @classmethod
    def create(cls, path: str | Path, cfg: TrainConfig) -> RunDir:
        path = Path(path)
        if path.exists() and not path.is_dir():
            raise ValueError(f"--out: {path} is a file, not a run directory")
        if path.exists() and any(path.iterdir()):
            raise ValueError(
                f"--out: {path} already holds files; continue it with --resume {path} "
                "or choose another --out"
            )
        path.mkdir(parents=True, exist_ok=True)
        (path / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
        return cls(path)

    @classmethod
    def open(cls, path: str | Path) -> tuple[RunDir, TrainConfig, dict]:
        """The run at ``path``, its configuration and its last checkpoint.

        Raises:
            CheckpointError: no, or an unreadable, ``checkpoint.pt``.
        """
        run = cls(Path(path))
        state = load_checkpoint(run.path / cls.CHECKPOINT)
        try:
            cfg = config_from_dict(json.loads(state["config"]), f"{run.path / cls.CHECKPOINT}")
        except (KeyError, TypeError, json.JSONDecodeError):
            raise CheckpointError(f"{run.path / cls.CHECKPOINT}: no configuration inside") from None
        return run, cfg, state

    @property
    def checkpoint(self) -> Path:
        return self.path / self.CHECKPOINT

    def save(self, cfg: TrainConfig, state: dict) -> Path:
        """Write the checkpoint (config included, so ``--resume`` needs nothing else)."""
        return save_checkpoint(self.checkpoint, dict(state, config=json.dumps(cfg.to_dict())))


# -- env and collector -----------------------------------------------------------------------
def load_curriculum(cfg: TrainConfig):
    """The run's :class:`~casn_marl.curriculum.DensityCurriculum` (``env.curriculum``), or
    None without one."""
    e = cfg.env
    if e.curriculum is None:
        return None
    path = shipped_file(e.curriculum)
    if not path.is_file():
        raise ValueError(f"env.curriculum: {e.curriculum}: not a curriculum file")
    return DensityCurriculum.from_file(path, max_humans=e.max_humans)


def make_env(
    cfg: TrainConfig,
    num_envs: int | None = None,
    seed: int | None = None,
    curriculum=None,
    **kwargs,
):
    """The training :class:`~casn_marl.torchrl.CASNEnv` of a run (curriculum included).

    Args:
        curriculum: a curriculum already read (a worker's copy, which needs no file on
            the worker's machine); None reads ``env.curriculum``.
    """
    from ..torchrl import CASNEnv

    e = cfg.env
    if curriculum is None:
        curriculum = load_curriculum(cfg)
    world = {"action_frame": e.action_frame, "gamma": cfg.gamma}
    if cfg.reward == "casn":
        world["discomfort_factor"] = tuple(e.casn_discomfort_factor)
    world.update(**e.world, **kwargs)
    return CASNEnv(
        num_envs or cfg.collector.num_envs,
        n_humans=e.n_humans,
        max_humans=e.max_humans,
        device=cfg.collector.device,
        seed=episode_seed_base(cfg.seed) if seed is None else seed,
        human_policy=e.human_policy,
        reward=cfg.reward,
        curriculum=curriculum,
        **world,
    )


def check_crowds_fit(env, samples: int = 1024, eval_counts=(), stages: bool = True) -> None:
    """Sample ``samples`` crowds of every curriculum stage at its largest count (or the
    env's crowd without a curriculum; unless ``stages`` is False), and of every count in
    ``eval_counts`` (the evaluation's, in the same world), so that a density its scenario
    cannot hold fails now, naming the stage, not when a run first reaches it (about 0.5 s
    a stage here; a density that fails on fewer than about one draw in a thousand can
    still pass).

    Raises:
        ConfigError: ``env.curriculum: stage i ('name'): ...``, ``env: ...`` or
            ``eval.n_humans: n: ...``.
    """
    from ..scenarios import sample_crowd
    from .config import ConfigError

    seeds = torch.arange(samples, dtype=torch.int64)
    if not stages:
        checks = []
    elif env.curriculum is None:
        checks = [("env", env.config, None)]
    else:
        checks = [
            (
                f"env.curriculum: stage {i} ({s.name!r})",
                env.config.replace(**s.config_overrides),
                max(s.counts),
            )
            for i, s in enumerate(env.curriculum.stages)
        ]
    slots = env.config.max_humans or 0
    checks += [
        (f"eval.n_humans: {n}", env.config.replace(n_humans=n, max_humans=max(n, slots)), n)
        for n in eval_counts
    ]
    seen = set()
    for where, config, count in checks:
        if (repr(config), count) in seen:  # stages that differ only in their rule
            continue
        seen.add((repr(config), count))
        try:
            sample_crowd(config, seeds, None if count is None else torch.full_like(seeds, count))
        except ValueError as exc:
            raise ConfigError(f"{where}: {exc}") from None


def make_collector(cfg: TrainConfig, env, policy, worker_states: list | None = None):
    """The run's TorchRL collector, endless, ``cfg.collector.frames`` frames a batch.

    ``cfg.collector.backend`` picks it: ``"single"``, TorchRL's ``Collector`` over ``env``
    in this process; ``"multi"``, ``MultiSyncCollector`` over ``workers`` processes;
    ``"ray"``, ``RayCollector`` over ``workers`` Ray actors (a local Ray of ``workers``
    CPUs without its dashboard, or the cluster at ``ray_address``). Each worker builds its
    own env of ``num_envs`` envs (:class:`WorkerEnv`); the batch is ``[K * B, T]`` either
    way, the workers' envs one after another, so the loops see one collector. The
    workers collect in step: the trainer's curriculum and weights reach them between
    batches (``update_policy_weights_``, the collector's own weight sync).

    A policy that reads its env's world (the value learner's lookahead keeps it as
    ``policy.env``) reads, in each worker, the world of that worker's env.

    The policies handle their own exploration and keys, so TorchRL's automatic policy
    transforms stay off.

    Args:
        worker_states: each worker env's :meth:`~casn_marl.torchrl.CASNEnv.state_dict`
            to continue from (:func:`collection_state` of a checkpoint), or None.
    """
    c = cfg.collector
    if c.backend == "single":
        from torchrl.collectors import Collector

        return Collector(
            env,
            policy,
            frames_per_batch=c.frames,
            total_frames=-1,
            device=c.device,
            auto_register_policy_transforms=False,
        )
    states = worker_states or [None] * c.workers
    if len(states) != c.workers:
        raise CheckpointError(
            f"checkpoint: {len(states)} worker envs saved, the run has {c.workers}"
        )
    makers = [WorkerEnv(cfg, w, states[w]) for w in range(c.workers)]
    policy = _for_workers(policy)
    if c.backend == "multi":
        from torchrl.collectors import MultiSyncCollector
        from torchrl.weight_update import SharedMemWeightSyncScheme

        collector = MultiSyncCollector(
            makers,
            policy,
            frames_per_batch=c.frames,
            total_frames=-1,
            device=c.device,
            cat_results=0,
            use_buffers=True,
            weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
            auto_register_policy_transforms=False,
        )
    else:
        collector = _ray_collector(cfg, makers, policy)
    collector.update_policy_weights_()  # the workers start from the trainer's weights
    if env.curriculum is not None:
        env.curriculum.sync(collector)  # and from its stage (on resume too)
    return collector


def join_ray_cluster(cfg: TrainConfig) -> None:
    """Connect to the Ray cluster at ``collector.ray_address`` (a no-op without one, or
    when Ray is already up), so a wrong address fails before the run writes anything.

    Raises:
        ValueError: no cluster answers at the address (``auto``: none runs here).
    """
    c = cfg.collector
    if c.backend != "ray" or c.ray_address is None:
        return
    import ray

    if ray.is_initialized():
        return
    try:
        ray.init(address=c.ray_address, log_to_driver=False)
    except ConnectionError as exc:
        raise ValueError(f"collector.ray_address: {c.ray_address!r}: {exc}") from None


def _ray_collector(cfg: TrainConfig, makers: list, policy):
    """``RayCollector``: one TorchRL ``Collector`` per actor, synchronous batches."""
    from torchrl.collectors import Collector
    from torchrl.collectors.distributed import RayCollector

    c = cfg.collector
    join_ray_cluster(cfg)
    # The actors' own prints (TorchRL's collector summaries) stay in Ray's logs.
    if c.ray_address is None:
        ray_init = {
            "num_cpus": c.workers,
            "include_dashboard": False,
            "log_to_driver": False,
            "logging_level": logging.ERROR,  # a private Ray: no start-up notices
        }
    else:
        ray_init = {"address": c.ray_address, "log_to_driver": False}
    # On CUDA each actor asks for a GPU; a local Ray shares this machine's among them.
    gpus = 0.0
    if c.device.startswith("cuda"):
        gpus = 1.0 if c.ray_address is not None else min(1.0, torch.cuda.device_count() / c.workers)
    return RayCollector(
        makers,
        policy,
        frames_per_batch=c.frames,
        total_frames=sys.maxsize,  # endless: RayCollector takes no -1
        device=c.device,
        collector_class=Collector,
        collector_kwargs={"auto_register_policy_transforms": False},
        ray_init_config=ray_init,
        remote_configs={"num_cpus": 1, "num_gpus": gpus},
        sync=True,
        postproc=_workers_into_envs,
    )


def _workers_into_envs(batch):
    """Ray's ``[K, B, T]`` stack of the workers' batches as ``[K * B, T]``."""
    return batch.reshape(-1, batch.shape[-1])


#: The env this process's worker built (:class:`WorkerEnv`), for policies that read it.
_WORKER_ENV: dict = {}


class WorkerEnv:
    """Builds worker ``w``'s :class:`~casn_marl.torchrl.CASNEnv` in its own process.

    Its episode seeds start at ``episode_seed_base(cfg.seed, w)`` (worker 0 plays the
    single collector's seeds), so no two workers play the same crowd, and ``state``
    (its env's state in a checkpoint) continues its episodes and seed counters after a
    restart. It also seeds the worker process's torch RNG (the policy's sampling) from
    ``cfg.seed`` and ``w``: the workers do not draw the same exploration.
    """

    def __init__(self, cfg: TrainConfig, worker: int, state: dict | None = None):
        self.cfg, self.worker, self.state = cfg, worker, state
        self.curriculum = load_curriculum(cfg)  # read here: workers need no curriculum file

    def __call__(self):
        seed = episode_seed_base(self.cfg.seed, self.worker)
        torch.manual_seed(seed + 1)
        env = make_env(self.cfg, seed=seed, curriculum=self.curriculum)
        if self.state is not None:
            env.load_state_dict(self.state)
        _WORKER_ENV["env"] = env
        return env


class _WorkerEnvRef:
    """Stands for the env of the worker process it is unpickled in (:class:`WorkerEnv`)."""

    def __getattr__(self, name):
        if name.startswith("__"):  # pickle's and copy's probes
            raise AttributeError(name)
        env = _WORKER_ENV.get("env")
        if env is None:
            raise RuntimeError(f"this process built no worker env; cannot read env.{name}")
        return getattr(env, name)


def _for_workers(policy):
    """``policy`` as the workers get it: one keeping its env as ``policy.env`` reads the
    worker's env instead. The copy shares the parameters and buffers, so the collector's
    weight sync sends what the trainer updates."""
    if "env" not in getattr(policy, "__dict__", {}):
        return policy
    shared = copy.copy(policy)
    shared.__dict__["env"] = _WorkerEnvRef()
    return shared


def collection_state(collector) -> dict:
    """What a checkpoint keeps of the collector: each worker env's state (``"workers"``,
    a list; empty for the single collector, whose env the loop saves itself)."""
    from torchrl.collectors import Collector

    if isinstance(collector, Collector):
        return {}
    return {"workers": collector.map_fn("env.state_dict")}


def start_collection(cfg: TrainConfig, run: RunDir, env, policy, state, progress: bool):
    """The collector, logger, episode log and batch count a loop starts from.

    On resume (``state``, a checkpoint) the workers' envs continue from the checkpoint's
    ``"collector"`` entry (:func:`collection_state`), and the RNG states are restored
    last, after everything that is built here, so the next batch draws what the
    interrupted run's would.

    Returns:
        ``(collector, logger, log, batches)``.
    """
    from ..checkpoint import set_rng_state

    saved = None if state is None else state.get("collector", {}).get("workers")
    collector = make_collector(cfg, env, policy, saved)
    logger = make_logger(cfg, run.path)
    log = EpisodeLog(run, total=cfg.episodes, progress=progress, state=state and state["log"])
    batches = 0 if state is None else int(state["batches"])
    if state is not None:
        set_rng_state(state["rng"])
    return collector, logger, log, batches


def advance_curriculum(env, collector, batch) -> dict[str, float]:
    """Feed the batch to the env's curriculum; tell the collector's env(s) a promotion.

    ``env`` is the trainer's env: the collecting one for the single collector, else the
    one whose curriculum decides for every worker (:meth:`~casn_marl.curriculum.
    DensityCurriculum.sync` reaches the workers' envs through ``map_fn``).

    Returns the curriculum's scalars for the logger (empty without a curriculum).
    """
    curriculum = env.curriculum
    if curriculum is None:
        return {}
    if curriculum.update(batch):
        curriculum.sync(collector)
    return curriculum.log_dict()


def make_logger(cfg: TrainConfig, out: Path):
    """TorchRL's CSVLogger by default; tensorboard or wandb when asked and installed."""
    from torchrl.record.loggers import CSVLogger

    if cfg.logger == "csv":
        return CSVLogger(exp_name="logs", log_dir=str(out))
    module = {"tensorboard": "tensorboard", "wandb": "wandb"}[cfg.logger]
    try:
        __import__(module)
    except ImportError:
        raise ValueError(
            f"logger: {cfg.logger!r} needs the {module!r} package (pip install {module})"
        ) from None
    if cfg.logger == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name="logs", log_dir=str(out))
    from torchrl.record.loggers import WandbLogger

    return WandbLogger(exp_name=out.name, save_dir=str(out))


def log_scalars(logger, scalars: dict, step: int) -> None:
    """Every finite float of ``scalars`` to the logger at ``step`` (frames)."""
    for k, v in scalars.items():
        if v is not None:
            logger.log_scalar(k, float(v), step=step)


# -- the episode log --------------------------------------------------------------------------
class EpisodeLog:
    """Finished episodes of each batch into ``episodes.csv`` and a rolling summary.

    Every finished episode (``("next", "done")``) becomes one row: its index, wall time,
    curriculum stage, worker count, episode seed and the per-episode entries of
    ``("next", "robot", "episode")``. :meth:`summary` is
    :func:`~casn_marl.metrics.summarize` over the last ``window`` episodes (an
    :class:`~casn_marl.curriculum.EpisodeWindow`, as a curriculum stage judges). On
    resume the file is cut back to the checkpoint's episode count, so rows written after
    the last checkpoint (by a run that was killed) are neither lost nor doubled: the
    resumed run writes them again, identically.

    Args:
        run: the run directory.
        window: episodes in the rolling summary.
        total: episodes the run will train (the progress bar's length).
        progress: draw a tqdm bar over episodes.
        state: :meth:`state_dict` of the checkpoint being resumed, or None.
    """

    COLUMNS = (
        "episode",
        "wall_s",
        "stage",
        "n_humans",
        "episode_seed",
        "success",
        "collision",
        "timeout",
        "nav_time",
        "steps",
        "discounted_return",
        "violation_steps_small",
        "violation_steps_medium",
        "violation_steps_large",
        "violation_sep_small",
        "violation_sep_medium",
        "violation_sep_large",
    )

    def __init__(
        self,
        run: RunDir,
        window: int = 500,
        total: int | None = None,
        progress: bool = True,
        state: dict | None = None,
    ):
        self.file = run.path / "episodes.csv"
        self.episodes = 0
        self.frames = 0
        self.elapsed = 0.0
        self._window = EpisodeWindow(window)
        if state is not None:
            self.episodes = int(state["episodes"])
            self.frames = int(state["frames"])
            self.elapsed = float(state["elapsed"])
            self._window.load_state_dict(state["recent"])
            self._truncate(self.episodes)
        else:
            with open(self.file, "w", newline="") as fh:
                csv.writer(fh).writerow(self.COLUMNS)
        self._t0 = time.time() - self.elapsed
        self._bar = None
        if progress:
            from tqdm.auto import tqdm

            self._bar = tqdm(total=total, initial=self.episodes, unit="ep")

    def _truncate(self, rows: int) -> None:
        """Keep the header and the first ``rows`` complete rows of ``episodes.csv``."""
        if not self.file.exists():
            raise CheckpointError(f"{self.file}: missing; cannot resume this run's episode log")
        lines = self.file.read_text().splitlines(keepends=True)
        complete = [line for line in lines if line.endswith("\n")]
        if len(complete) < rows + 1:
            raise CheckpointError(
                f"{self.file}: {len(complete) - 1} rows, the checkpoint needs {rows}"
            )
        tmp = self.file.with_name(self.file.name + ".tmp")
        tmp.write_text("".join(complete[: rows + 1]))
        tmp.replace(self.file)

    def add(self, batch) -> int:
        """Read a collected batch; returns how many episodes it finished."""
        mask = batch.get(("collector", "mask"), None)
        self.frames += int(mask.sum()) if mask is not None else batch.numel()
        done = batch.get(("next", "done"))[..., 0]
        if mask is not None:
            done = done & mask
        finished = batch.get(("next", "robot", "episode"))[done]
        n = finished.shape[0]
        if n:
            flat = {k: finished.get(k).reshape(n, -1).cpu() for k in EPISODE_KEYS}
            self._write(
                flat,
                batch.get(("next", "curriculum", "stage"))[done].cpu(),
                batch.get(("curriculum", "n_humans"))[done].cpu(),
                batch.get(("next", "robot", "info", "episode_seed"))[done].reshape(n).cpu(),
            )
            self._window.add(flat)
            self.episodes += n
        if self._bar is not None:
            self._bar.update(n)
            self._bar.set_postfix(self._postfix(batch), refresh=False)
        return n

    def _postfix(self, batch) -> dict:
        post = {"stage": int(batch.get(("next", "curriculum", "stage")).max())}
        post["humans"] = f"{float(batch.get(('curriculum', 'n_humans')).double().mean()):.1f}"
        s = self.summary()
        if s is not None:
            post["success"] = f"{s['success_rate']:.2f}"
            post["collision"] = f"{s['collision_rate']:.2f}"
            post["viol s/m/l"] = "/".join(
                f"{s[f'violation_freq_{z}']:.3f}" for z in ("small", "medium", "large")
            )
        return post

    def summary(self) -> dict | None:
        """:func:`~casn_marl.metrics.summarize` of the last ``window`` finished episodes
        (None before any)."""
        return self._window.summary()

    def scalars(self) -> dict[str, float]:
        """``episodes``, ``frames`` and the rolling summary as ``train/<key>``."""
        out = {"episodes": float(self.episodes), "frames": float(self.frames)}
        for k, v in (self.summary() or {}).items():
            if v is not None and k != "episodes":
                out[f"train/{k}"] = float(v)
        return out

    def done(self, cfg: TrainConfig) -> bool:
        """Whether the run's budget (episodes, or frames) is spent."""
        return self.episodes >= cfg.episodes or (
            cfg.frames is not None and self.frames >= cfg.frames
        )

    def _write(self, flat, stage, n_humans, seeds) -> None:
        self.elapsed = time.time() - self._t0
        vs = flat["violation_steps"].tolist()
        vsep = flat["violation_separation_sum"].tolist()
        with open(self.file, "a", newline="") as fh:
            w = csv.writer(fh)
            for i in range(stage.shape[0]):
                w.writerow(
                    [
                        self.episodes + i,
                        f"{self.elapsed:.1f}",
                        int(stage[i]),
                        int(n_humans[i]),
                        int(seeds[i]),
                        int(flat["success"][i]),
                        int(flat["collision"][i]),
                        int(flat["timeout"][i]),
                        f"{float(flat['nav_time'][i]):.2f}",
                        int(flat["steps"][i]),
                        f"{float(flat['discounted_return'][i]):.5f}",
                        *vs[i],
                        *(f"{x:.5f}" for x in vsep[i]),
                    ]
                )

    def state_dict(self) -> dict:
        return {
            "episodes": self.episodes,
            "frames": self.frames,
            "elapsed": time.time() - self._t0,
            "recent": self._window.state_dict(),
        }

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
