"""One Trainer and one set of jitted trainer functions per (config, member count), shared by the
``train.run`` calls of a test module: import ``shared_jit`` (an autouse, module-scoped fixture)
into the module, and its runs neither re-trace nor re-build (~30 s each on a 2-core CPU).

``shared_make_train`` stands in for ``train.make_train`` and ``shared_shard_train`` for
``sharding.shard_train`` while a module's tests run.
"""

import jax
import pytest

from cqm_jax import sharding, train
from cqm_jax.trainer import make_train

_TRAINERS, _JITTED = {}, {}
_shard_train = sharding.shard_train  # the real one, taken before any patching


def shared_make_train(cfg, env, n_members=None):
    """``make_train``, one Trainer per (config, member count)."""
    key = (cfg, n_members or cfg.seeds)
    if key not in _TRAINERS:
        _TRAINERS[key] = make_train(cfg, env, n_members)
    return _TRAINERS[key]


def shared_shard_train(trainer, key, hparams, devices=None, compiler_options=None):
    """``sharding.shard_train``, built once per trainer; ``hparams`` placed like the first ones."""
    if id(trainer) not in _JITTED:
        _JITTED[id(trainer)] = (trainer, _shard_train(trainer, key, hparams, devices,
                                                      compiler_options))
    init_fn, chunk_fn, hp, state_sh, mesh = _JITTED[id(trainer)][1]
    hparams = jax.device_put(hparams, jax.tree.map(lambda x: x.sharding, hp))
    return init_fn, chunk_fn, hparams, state_sh, mesh


@pytest.fixture(scope="module", autouse=True)
def shared_jit():
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(train, "make_train", shared_make_train)
        mp.setattr(sharding, "shard_train", shared_shard_train)
        yield
