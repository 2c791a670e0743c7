"""The run's TorchRL collector: in this process, in K processes, or on K Ray actors.

Every backend yields ``[K * B, T]`` batches (the workers' envs one after another), so the
loops see one collector; :func:`collection_state` is what a checkpoint keeps of it.
"""

from __future__ import annotations

import copy
import logging
import socket
import sys

import torch

from ..checkpoint import CheckpointError
from .base import TrainConfig, episode_seed_base
from .envs import load_curriculum, make_env

__all__ = [
    "make_collector",
    "join_ray_cluster",
    "resume_cluster",
    "collection_state",
    "WorkerEnv",
    "RAY_PROBE_TIMEOUT_S",
]

#: Seconds a ``host:port`` Ray address has to accept a TCP connection before ``ray.init``
#: is tried (which waits minutes on an address where nothing answers).
RAY_PROBE_TIMEOUT_S = 3.0


def make_collector(
    cfg: TrainConfig,
    env,
    policy,
    worker_states: list | None = None,
    worker_rngs: list | None = None,
):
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
        worker_rngs: each worker process's torch RNG state (:func:`collection_state`'s
            ``"rngs"``), restored once the workers are built, or None.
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
    if worker_rngs:  # each worker's sampling continues where the checkpoint left it
        collector.map_fn("env.set_process_rng_state", [(r,) for r in worker_rngs])
    collector.update_policy_weights_()  # the workers start from the trainer's weights
    if env.curriculum is not None:
        env.curriculum.sync(collector)  # and from its stage (on resume too)
    return collector


def join_ray_cluster(cfg: TrainConfig) -> None:
    """Connect to the Ray cluster at ``collector.ray_address`` (a no-op without one, or
    when Ray is already up), so a wrong address fails before the run writes anything.

    A ``host:port`` address must first accept a TCP connection within
    :data:`RAY_PROBE_TIMEOUT_S` seconds (``ray.init`` would wait minutes).

    Raises:
        ValueError: no cluster answers at the address (``auto``: none runs here).
    """
    c = cfg.collector
    if c.backend != "ray" or c.ray_address is None:
        return
    import ray

    if ray.is_initialized():
        return
    if c.ray_address != "auto":
        _probe(c.ray_address)
    try:
        ray.init(address=c.ray_address, log_to_driver=False)
    except ConnectionError as exc:
        raise ValueError(f"collector.ray_address: {c.ray_address!r}: {exc}") from None


def _probe(address: str) -> None:
    """Raise a ValueError naming ``address`` (``host:port``) unless it accepts a TCP
    connection within :data:`RAY_PROBE_TIMEOUT_S` seconds."""
    host, _, port = address.rpartition(":")
    try:
        socket.create_connection((host.strip("[]"), int(port)), RAY_PROBE_TIMEOUT_S).close()
    except OSError as exc:
        if isinstance(exc, TimeoutError):
            reason = f"no answer within {RAY_PROBE_TIMEOUT_S:g} s"
        else:
            reason = exc.strerror or str(exc)
        raise ValueError(
            f"collector.ray_address: {address!r}: no Ray cluster answers there ({reason})"
        ) from None


def resume_cluster(cfg: TrainConfig, ray_address: str | None) -> None:
    """Give a resumed run the Ray cluster its caller names, never one its checkpoint names.

    A checksum tells a damaged checkpoint from a good one, not who wrote it, and Ray
    exchanges pickles with its cluster: a checkpoint that could choose the address could
    point the run at anyone's. ``cfg`` (read from the checkpoint) gets ``ray_address``;
    the checkpoint's backend and worker count stay (a local Ray starts without an address).

    Raises:
        ValueError: the run joined a cluster and ``ray_address`` is None.
    """
    saved, cfg.collector.ray_address = cfg.collector.ray_address, ray_address
    if saved is not None and ray_address is None:
        raise ValueError(
            f"--ray-address: the run joined the Ray cluster at {saved!r}; a resumed run joins "
            "only the cluster its command line names: pass --ray-address again"
        )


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
        # The process's torch RNG (the policy's sampling here), for checkpoints (map_fn).
        env.process_rng_state, env.set_process_rng_state = torch.get_rng_state, _set_torch_rng
        _WORKER_ENV["env"] = env
        return env


def _set_torch_rng(state: torch.Tensor) -> None:
    """Restore a worker process's torch RNG (a checkpoint's ``collector.rngs`` entry)."""
    if not isinstance(state, torch.Tensor) or state.dtype != torch.uint8:
        raise CheckpointError("checkpoint: collector.rngs holds no torch RNG state")
    torch.set_rng_state(state)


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
    a list) and each worker process's torch RNG state (``"rngs"``, a list: the policy's
    sampling there); empty for the single collector, whose env and RNG the loop saves
    itself."""
    from torchrl.collectors import Collector

    if isinstance(collector, Collector):
        return {}
    return {
        "workers": collector.map_fn("env.state_dict"),
        "rngs": collector.map_fn("env.process_rng_state"),
    }
