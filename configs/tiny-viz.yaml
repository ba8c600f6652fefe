# The smallest image-env config that runs every part of the loop (tests): 16x16 images, 20-step
# episodes (horizon override), tiny networks. Not for learning.
env: PointNMaze-Viz
image_size: 16
horizon: 20
env_steps: 160
num_envs: 2
iters_per_chunk: 2
hidden: [16, 16]
batch_size: 16
buffer_size: 1000
updates_per_step: 0.1
random_episodes: 2
num_codes: 8
code_dim: 4
vq_batch_size: 16
vq_updates_per_step: 0.05
vq_buffer_size: 1000
max_waypoints: 4
top_k: 4
graph_every: 2
cutoff: 5.0
goal_noise: 0.0
beta: -3.0
kappa: 0.002
kde_samples: 100
encoder_features: 8
encoder_filters: 8
encoder_strides: [2, 2]
landmark_candidates: 64
checkpoint_every: 1
plot_every: 1
