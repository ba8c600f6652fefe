# Small CPU default: PointNMaze with tiny networks, so `python -m cqm_jax.train` shows the whole
# loop (curriculum, graph, waypoints, alpha) on a laptop CPU in minutes. Not the paper's sizes:
# see PointNMaze.yaml for those.
env: PointNMaze
env_steps: 48000
num_envs: 8
iters_per_chunk: 5
hidden: [128, 128]
batch_size: 256
buffer_size: 120000
updates_per_step: 1.0
num_codes: 32
code_dim: 16
vq_hidden: [64, 64]
vq_batch_size: 256
vq_updates_per_step: 0.1
max_waypoints: 12
top_k: 10
# 2000 as the presets (was 1000 until session 8): at 1000 the Monte-Carlo KL of a trained
# member reads 15-25 around Eq. 6's threshold of 21 and 19-34 % of refits dropped alpha below
# 0.9 with nothing changed; at 2000, 8-15 and 3-16 % (benchmarks/results/kl_noise_pointn_cpu_session8.md,
# benchmarks/results/pointn_cpu_default_kde2000_session8/). Same run time on this CPU.
kde_samples: 2000
cutoff: 10.0
goal_noise: 2.0
vq_buffer_size: 10000
beta: -20.0
kappa: 1.0
checkpoint_every: 4
plot_every: 4
# Ours: KDE bandwidth 0.2 in the z-normalised 6-d observation space (SPEC gives MEGA's 0.1, made
# for x-y goal spaces). At 0.1 alpha stays < 0.25 even when the agent covers the goal cell and
# arrives with one heading; at 0.2 it is 1 there and ~0 half a maze away
# (benchmarks/kde_calibration.py, results in benchmarks/results/kde_calibration_pointn_*).
kde_bandwidth: 0.2
