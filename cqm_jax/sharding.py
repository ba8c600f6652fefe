"""Spreading members (seeds x sweep points) over all local devices with ``jax.sharding``.

Members never communicate, so the member axis of the state, of the hyperparameters and of the
metrics is partitioned over a 1-d ``Mesh`` of devices and XLA's SPMD partitioner compiles one
program that runs each device's members locally (no hand-written communication). The shared
counters (iteration, env steps) are replicated. One device (a single GPU, or the CPU) gives a
trivial mesh and the same program as without sharding.

Past one host: ``jax.distributed.initialize()`` on every host, then ``jax.devices()`` (global)
instead of ``jax.local_devices()`` for the mesh, and each host would feed and read only its
addressable shards (``jax.make_array_from_process_local_data``); orbax already saves and
restores such global arrays shard by shard. Nothing here needs more than that change.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

AXIS = "members"


def member_mesh(n_members: int, devices=None) -> Mesh:
    """A 1-d mesh over as many devices as evenly divide ``n_members`` (at most all local ones)."""
    devices = list(jax.local_devices() if devices is None else devices)
    n = max(d for d in range(1, len(devices) + 1) if n_members % d == 0)
    return Mesh(np.array(devices[:n]), (AXIS,))


def state_shardings(abstract_state, mesh: Mesh):
    """NamedShardings for a ``RunState``: ``members.*`` split on their leading axis, the rest
    replicated."""
    def one(path, leaf):
        names = [getattr(k, "name", None) for k in path]
        spec = P(AXIS) if names and names[0] == "members" else P()
        return NamedSharding(mesh, spec)
    return jax.tree_util.tree_map_with_path(one, abstract_state)


def member_axis_sharding(mesh: Mesh) -> NamedSharding:
    """For arrays whose leading axis is the member axis (hyperparameters)."""
    return NamedSharding(mesh, P(AXIS))


def metrics_shardings(abstract_metrics, mesh: Mesh):
    """Chunk metrics are (iterations, members); ``env_steps`` (iterations,) is replicated."""
    return jax.tree.map(
        lambda x: NamedSharding(mesh, P(None, AXIS) if len(x.shape) == 2 else P()),
        abstract_metrics)


def shard_train(trainer, key, hparams, devices=None, compiler_options=None):
    """Jitted, sharded ``init`` and ``train_chunk`` plus the placed hyperparameters.

    Returns ``(init_fn, chunk_fn, hparams, state_sh, mesh)``: ``init_fn(key, hparams)`` builds
    the state already placed by ``state_sh`` (committed, as a restored checkpoint is, so a fresh
    and a resumed state reach ``chunk_fn`` alike: one trace, one compile; ``hparams`` optional,
    see ``Trainer.init``); ``chunk_fn(state, hparams)`` keeps it so (the state is donated).
    ``compiler_options``: XLA options for ``chunk_fn`` (``jax.jit``'s, e.g.
    ``{"xla_backend_optimization_level": 3}``).
    """
    if compiler_options is not None and not isinstance(compiler_options, dict):
        raise ValueError(f"compiler_options: must be a dict or None, got {compiler_options!r}")
    mesh = member_mesh(trainer.n_members, devices)
    abstract = jax.eval_shape(trainer.init, key)
    if mesh.devices.size == 1:  # one device: plain jits, the same program as without sharding
        dev = mesh.devices.flat[0]
        state_sh = jax.tree.map(lambda _: jax.sharding.SingleDeviceSharding(dev), abstract)
        return (jax.jit(trainer.init, out_shardings=state_sh),
                jax.jit(trainer.train_chunk, donate_argnums=0,
                        compiler_options=compiler_options),
                jax.device_put(hparams, dev), state_sh, mesh)
    state_sh = state_shardings(abstract, mesh)
    hp_sh = jax.tree.map(lambda _: member_axis_sharding(mesh), hparams)
    hparams = jax.device_put(hparams, hp_sh)
    met_sh = metrics_shardings(jax.eval_shape(trainer.train_chunk, abstract, hparams)[1], mesh)
    init_fn = jax.jit(trainer.init, out_shardings=state_sh)
    chunk_fn = jax.jit(trainer.train_chunk, in_shardings=(state_sh, hp_sh),
                       out_shardings=(state_sh, met_sh), donate_argnums=0,
                       compiler_options=compiler_options)
    return init_fn, chunk_fn, hparams, state_sh, mesh
