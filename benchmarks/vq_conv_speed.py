"""The image pieces' convolutions on the device: one conv VQ-VAE update and one agent conv
encoder's forward + backward, per variant, vmapped over members.

    python benchmarks/vq_conv_speed.py --members 4 --out $OUT/vq_conv_speed.json   # on a GPU
    python benchmarks/vq_conv_speed.py --members 1 --steps 2 --repeats 1 --batch 8   # CPU check

Why: session 35's first PointNMaze-Viz run on an H200 made 89 env steps/s for 4 members, and a
profile of one chunk put the conv VQ-VAE's update (its decoder's transposed convolutions above
all) at ~62 % of the kernel time and the agent's ``PixelEncoder`` at ~27 %.

Pieces (each a ``lax.scan`` of ``--steps`` steps inside one jit, vmapped over ``--members``,
median of ``--repeats`` timed calls after a warm-up; lower + compile timed apart):
  vq_<upsample>[_bf16]   ``VQVAE.update`` at batch ``--batch`` on random 64x64x3 uint8 images,
                         decoder upsampling ``transpose`` (the trainer's until session 35)
                         or ``subpixel`` (its ``vq_upsample`` default since);
                         ``_bf16``: traced under ``jax.default_matmul_precision("bfloat16")``
  enc[_bf16]             ``PixelEncoder`` (the -Viz presets' 32 filters, strides 2,2,2,1,
                         50 features) forward + backward of a scalar loss at batch ``--batch``,
                         with an Adam step
  agent[_unpaired]       one TD3 ``Agent.update`` of the -Viz presets' image agent (3 x 256
                         heads, the encoder above), agent and graph batches of ``--batch``,
                         the actor every 2nd step as the trainer schedules it; ``agent``
                         (``fuse_critics`` on, the GPU default since session 36) stacks each
                         (observation, goal) pair into one encoder call (``encode_pair``),
                         ``_unpaired`` (off, the CPU default and the code before) encodes
                         them one by one: 6 against 12 encoder calls an update
  *_bf16conv             the piece with ``conv_dtype`` bfloat16 (the trainer's option since
                         session 37: every convolution computes in bfloat16, parameters and
                         the Dense layers float32); ``agent_bf16conv`` stacks pairs as ``agent``
  agent_bf16conv_shift4  ``agent_bf16conv`` with ``image_shift`` 4 (DrQ's random shift on every
                         image the update reads, session 38): what the shift costs
  *_matmul               the piece with ``conv_impl`` "matmul" (session 38: every convolution
                         as strided slices and one matmul, ``networks.MatmulConv``, the same
                         parameters): vmapped over ``--members`` these are batched matmuls, where
                         ``nn.Conv``'s become grouped convolutions (session 35: 9.5-14x one
                         member for 4); ``enc_matmul``, ``agent_matmul``,
                         ``agent_bf16conv_matmul``, ``vq_subpixel_matmul``,
                         ``vq_subpixel_bf16conv_matmul``
Prints a table (ms per step of all members together, and per member) and writes the JSON with
``--out`` (a Markdown table beside it).
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.component_speed import _time as time_piece  # noqa: E402
from benchmarks.results_io import save_results  # noqa: E402

PIECES = ("vq_transpose", "vq_subpixel", "vq_transpose_bf16", "vq_subpixel_bf16", "enc", "enc_bf16",
          "agent", "agent_unpaired", "vq_subpixel_bf16conv", "enc_bf16conv", "agent_bf16conv",
          "agent_bf16conv_shift4", "enc_matmul", "agent_matmul", "agent_bf16conv_matmul",
          "vq_subpixel_matmul", "vq_subpixel_bf16conv_matmul")


def build(piece: str, members: int, batch: int, steps: int, image: int):
    """``(fn, args)``: ``fn(*args)`` runs ``steps`` updates of the piece for every member."""
    import jax
    import jax.numpy as jnp
    import optax

    from cqm_jax.agents import make_agent
    from cqm_jax.baseline import default_baseline_hparams
    from cqm_jax.buffer import Batch
    from cqm_jax.networks import PixelEncoder
    from cqm_jax.vqvae import make_vqvae

    shape = (image, image, 3)
    conv_dtype = "bfloat16" if "_bf16conv" in piece else "float32"
    conv_impl = "matmul" if piece.endswith("_matmul") else "xla"
    keys = jax.random.split(jax.random.key(0), members)
    imgs = jax.random.randint(jax.random.key(1), (members, 4 * batch) + shape, 0, 256
                              ).astype(jnp.uint8)

    def batch_of(pool, k):
        return pool[jax.random.randint(k, (batch,), 0, pool.shape[0])]

    if piece.startswith("vq_"):
        upsample = piece.split("_")[1]
        vq = make_vqvae(image * image * 3, 128, 32, encoder="conv", image_shape=shape,
                        upsample=upsample, conv_dtype=conv_dtype, conv_impl=conv_impl)
        state = jax.vmap(vq.init)(keys)

        def step(s, pool, kk):
            s, m = vq.update(s, batch_of(pool, kk), 3e-4)
            return s, m["loss"]
    elif piece.startswith("agent"):
        agent = make_agent("td3", image * image * 3, 2, [-1.0, -1.0], [1.0, 1.0],
                           image_shape=shape, fuse_critics=piece != "agent_unpaired",
                           conv_dtype=conv_dtype, image_shift=4 if piece.endswith("_shift4") else 0,
                           conv_impl=conv_impl)
        state = jax.vmap(agent.init)(keys)
        hp = default_baseline_hparams("td3")

        def batch_at(pool, kk):
            k1, k2, k3 = jax.random.split(kk, 3)
            return Batch(obs=batch_of(pool, k1), action=jnp.zeros((batch, 2)),
                         next_obs=batch_of(pool, k2), goal=batch_of(pool, k3),
                         reward=-jnp.ones(batch))

        def step(s, pool, kk):
            k1, k2, k3 = jax.random.split(kk, 3)
            s, m = agent.update(s, batch_at(pool, k1), batch_at(pool, k2), k3, hp)
            return s, m["critic_loss"]
    else:
        enc = PixelEncoder(50, 32, (2, 2, 2, 1), jnp.dtype(conv_dtype), conv_impl)
        opt = optax.adam(3e-4)
        params = jax.vmap(lambda k: enc.init(k, jnp.zeros((1,) + shape, jnp.uint8)))(keys)
        state = (params, jax.vmap(opt.init)(params))

        def step(s, pool, kk):
            p, o = s
            x = batch_of(pool, kk)
            loss, g = jax.value_and_grad(lambda q: jnp.mean(enc.apply(q, x) ** 2))(p)
            u, o = opt.update(g, o, p)
            return (optax.apply_updates(p, u), o), loss

    def one(s, pool, k):  # one member: ``steps`` steps of the piece in a scan
        return jax.lax.scan(lambda c, kk: step(c, pool, kk), s, jax.random.split(k, steps))

    precision = "bfloat16" if piece.endswith("_bf16") else None

    def fn(s, pool, ks):
        if precision is None:
            return jax.vmap(one)(s, pool, ks)
        with jax.default_matmul_precision(precision):
            return jax.vmap(one)(s, pool, ks)

    return fn, (state, imgs, keys)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--members", type=int, default=4)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--steps", type=int, default=50, help="updates per timed call")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--image", type=int, default=64)
    ap.add_argument("--pieces", default=",".join(PIECES))
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    pieces = [p for p in args.pieces.split(",") if p]
    for p in pieces:
        if p not in PIECES:
            raise ValueError(f"--pieces: unknown piece {p!r} (known: {', '.join(PIECES)})")
    for name in ("members", "batch", "steps", "repeats"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.image < 16 or args.image % 16:
        raise ValueError(f"--image must be a multiple of 16, got {args.image}")
    import jax
    rows = []
    print(f"device {jax.devices()[0].device_kind}, {args.members} member(s), batch {args.batch}, "
          f"{args.steps} steps per call", flush=True)
    for p in pieces:
        fn, fargs = build(p, args.members, args.batch, args.steps, args.image)
        run_s, compile_s = time_piece(fn, fargs, args.repeats)
        ms = 1000 * run_s / args.steps
        rows.append(dict(piece=p, members=args.members, batch=args.batch, steps=args.steps,
                         ms_per_step=ms, ms_per_member_step=ms / args.members,
                         compile_s=compile_s))
        print(f"{p:20s} {ms:9.3f} ms/step  {ms / args.members:9.3f} ms/member-step  "
              f"compile {compile_s:.1f} s", flush=True)
    lines = ["| piece | members | batch | ms per step | ms per member-step | compile s |",
             "|---|---:|---:|---:|---:|---:|"]
    lines += [f"| {r['piece']} | {r['members']} | {r['batch']} | {r['ms_per_step']:.3f} | "
              f"{r['ms_per_member_step']:.3f} | {r['compile_s']:.1f} |" for r in rows]
    print("\n".join(lines))
    save_results(args.out, rows)
    if args.out:
        with open(os.path.splitext(args.out)[0] + ".md", "w") as f:
            f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
