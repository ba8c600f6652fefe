"""Checkpoints of the entire training state with orbax, written atomically, restored strictly.

A checkpoint directory ``<run_dir>/checkpoints/<chunk>/`` holds the whole ``RunState`` pytree
(parameters, optimiser states, targets, codebook, graph, curriculum, buffers, keys, counters)
plus a small JSON of host-side progress (chunk index, metrics rows written). Orbax writes into
a temporary directory and renames it when complete, so an interrupted save never leaves a
half checkpoint that looks whole. Restoring takes the abstract structure of a freshly built
state (``jax.eval_shape`` of ``init``): a checkpoint whose tree, shapes or dtypes differ from
it is refused with a message, never loaded into the wrong structure. No pickle anywhere.
"""

from __future__ import annotations

import json
import os

import jax
import numpy as np
import orbax.checkpoint as ocp


class CheckpointError(ValueError):
    """A checkpoint that cannot be restored into the expected structure."""


def _manager(ckpt_dir: str, max_to_keep: int = 2) -> ocp.CheckpointManager:
    opts = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True,
                                        enable_async_checkpointing=False)
    return ocp.CheckpointManager(
        os.path.abspath(ckpt_dir), options=opts,
        item_handlers={"state": ocp.StandardCheckpointHandler(),
                       "progress": ocp.JsonCheckpointHandler()})


def save(ckpt_dir: str, step: int, state, progress: dict) -> None:
    """Save ``state`` (a pytree of arrays) and ``progress`` (JSON-able) as checkpoint ``step``."""
    # PRNG keys are stored as their raw uint32 data so the checkpoint holds plain arrays only.
    raw = jax.tree.map(_to_raw, state)
    with _manager(ckpt_dir) as mgr:
        mgr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(raw),
                                               progress=ocp.args.JsonSave(progress)), force=True)
        mgr.wait_until_finished()


def latest_step(ckpt_dir: str) -> int | None:
    if not os.path.isdir(ckpt_dir):
        return None
    with _manager(ckpt_dir) as mgr:
        return mgr.latest_step()


def restore(ckpt_dir: str, abstract_state, step: int | None = None, shardings=None):
    """Restore ``(state, progress)`` into the structure of ``abstract_state``, placed with
    ``shardings`` (a matching tree of ``jax.sharding.Sharding``; default: the first device).

    Raises :class:`CheckpointError` (a ``ValueError``) when there is no checkpoint, when it is
    unreadable or when its tree, shapes or dtypes do not match.
    """
    step = latest_step(ckpt_dir) if step is None else step
    if step is None:
        raise CheckpointError(f"resume: no checkpoint found in {ckpt_dir}")
    if shardings is None:
        shardings = jax.tree.map(lambda _: jax.sharding.SingleDeviceSharding(jax.devices()[0]),
                                 abstract_state)
    target = jax.tree.map(_abstract_raw, abstract_state, shardings)
    try:
        with _manager(ckpt_dir) as mgr:
            meta = mgr.item_metadata(step)
            _check_structure(meta["state"], target)
            out = mgr.restore(step, args=ocp.args.Composite(
                state=ocp.args.StandardRestore(target), progress=ocp.args.JsonRestore()))
    except CheckpointError:
        raise
    except Exception as e:  # orbax/tensorstore errors for corrupt or foreign files
        raise CheckpointError(f"resume: checkpoint {step} in {ckpt_dir} cannot be read "
                              f"({type(e).__name__}: {str(e)[:300]})") from None
    state = jax.tree.map(_from_raw, out["state"], abstract_state)
    return state, dict(out["progress"])


def _check_structure(meta_tree, target) -> None:
    try:
        flat_meta = jax.tree_util.tree_flatten_with_path(meta_tree)[0]
    except Exception as e:
        raise CheckpointError(f"resume: unreadable checkpoint metadata ({e})") from None
    flat_target = jax.tree_util.tree_flatten_with_path(target)[0]
    meta = {_path_str(p): v for p, v in flat_meta}
    want = {_path_str(p): v for p, v in flat_target}
    missing, extra = sorted(set(want) - set(meta)), sorted(set(meta) - set(want))
    if missing or extra:
        raise CheckpointError(f"resume: checkpoint structure differs from this config's state: "
                              f"missing {missing[:5]}, unexpected {extra[:5]}")
    for k, w in want.items():
        m = meta[k]
        shape = tuple(getattr(m, "shape", ()) or ())
        if shape != tuple(w.shape):
            raise CheckpointError(f"resume: {k} has shape {shape} in the checkpoint, "
                                  f"{tuple(w.shape)} expected")
        dtype = getattr(m, "dtype", None)
        if dtype is not None and np.dtype(dtype) != np.dtype(w.dtype):
            raise CheckpointError(f"resume: {k} has dtype {dtype} in the checkpoint, "
                                  f"{w.dtype} expected")


def _path_str(path) -> str:
    """A tree path as ``a/b/0``, the same for dataclass attributes and orbax's dict keys."""
    parts = []
    for k in path:
        for attr in ("name", "key", "idx"):
            if hasattr(k, attr):
                parts.append(str(getattr(k, attr)))
                break
        else:
            parts.append(str(k))
    return "/".join(parts)


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _to_raw(x):
    return jax.random.key_data(x) if _is_key(x) else x


def _abstract_raw(x, sharding):
    if _is_key(x):
        raw = jax.eval_shape(jax.random.key_data, x)
        return jax.ShapeDtypeStruct(raw.shape, raw.dtype, sharding=sharding)
    return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding)


def _from_raw(raw, like):
    return jax.random.wrap_key_data(raw) if _is_key(like) else raw


def write_json_atomic(path: str, obj) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1)
    os.replace(tmp, path)
