# Paper values (SPEC section 2, paper Appendix D tables) for Point3WayMaze.
env: Point3WayMaze
agent: td3
env_steps: 1000000
num_envs: 32
iters_per_chunk: 5
hidden: [256, 256, 256]
batch_size: 1024
buffer_size: 2500000
updates_per_step: 1.0
num_codes: 128
code_dim: 64
vq_hidden: [256, 256]
max_nodes: 300
graph_every: 1
top_k: 20
cutoff: 10.0
goal_noise: 2.0
vq_buffer_size: 50000
beta: -20.0
kappa: 1.0
# Ours: KDE bandwidth 0.2 in the z-normalised 6-d observation space (SPEC gives MEGA's 0.1, made
# for x-y goal spaces). At 0.1 alpha stays < 0.25 even when the agent covers the goal cell and
# arrives with one heading; at 0.2 it is 1 there and ~0 half a maze away
# (benchmarks/kde_calibration.py, results in benchmarks/results/kde_calibration_pointn_*).
kde_bandwidth: 0.2
