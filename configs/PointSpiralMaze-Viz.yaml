# PointSpiralMaze-Viz: CQM on 64x64 top-down images, actions in global x-y (paper Sec. 5, Fig. 6;
# Appendix D tables).
# Paper: TD3, batch 128 (IMG), 128 codes of latent 32, cutoff 5, no curriculum-goal noise ("-"),
#   VQ buffer 1e5, beta -3, kappa 2e-3, critic 3 x 256, one gradient step per env step, M = 5.
# Ours: num_envs 16, env_steps, iters_per_chunk, the critic encoder (DrQ / SAC-AE style conv,
#   docs/VISION.md) and the RL buffer of 5e5 transitions instead of the paper's 2.5e6, so that 4
#   seeds fit one 78 GB H100: per seed the image buffer is 2000 episodes x 251 steps x (12288 B
#   image + 24 B state) + actions + one goal image per episode = 6.21e9 B (5.8 GiB); the rest of
#   a member's state is ~0.03 GiB (5.81 GiB in all); 4 seeds 23.2 GiB (the trainer prints this
#   count at start). Transients (rollouts, batches, chunked encodes) are well under 5 GiB.
#   The VQ buffer (1e5 = its last 400 episodes) is the recent end of the RL buffer, not a copy.
env: PointSpiralMaze-Viz
agent: td3
image_size: 64
env_steps: 2000000
num_envs: 16
iters_per_chunk: 2
hidden: [256, 256, 256]
batch_size: 128
buffer_size: 500000
updates_per_step: 1.0
num_codes: 128
code_dim: 32
vq_batch_size: 128
vq_updates_per_step: 1.0
vq_buffer_size: 100000
max_nodes: 300
graph_every: 1
top_k: 20
cutoff: 5.0
goal_noise: 0.0
beta: -3.0
kappa: 0.002
kde_samples: 2000
# Ours (session 43): resample the unused VQ codes after every 100 VQ updates. On these top-down
# images (the agent a few pixels) the VQ-VAE fell to one code within its first iteration on
# every GPU run, and one seed never left it (one graph node to 88k); on the CPU, 3 of 3 seeds
# kept one code without this and 74-78 with it (benchmarks/results/vq_image_warmup_cpu_session43/).
vq_resample_every: 100
encoder_features: 50
encoder_filters: 32
encoder_strides: [2, 2, 2, 1]
landmark_candidates: 2048
checkpoint_every: 20
plot_every: 5
