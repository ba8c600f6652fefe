# The smallest config that runs every part of the loop: used by the tests.
env: PointNMaze
env_steps: 1200
num_envs: 2
iters_per_chunk: 2
hidden: [16, 16]
batch_size: 32
buffer_size: 3000
updates_per_step: 0.02
random_episodes: 2
num_codes: 8
code_dim: 4
vq_hidden: [16]
vq_batch_size: 32
vq_updates_per_step: 0.02
vq_buffer_size: 1500
max_waypoints: 4
top_k: 4
graph_every: 2
kde_samples: 200
checkpoint_every: 1
plot_every: 1
