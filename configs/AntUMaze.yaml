# Paper values (SPEC section 2, paper Appendix D tables) for AntUMaze (SAC, as the paper).
env: AntUMaze
agent: sac
env_steps: 1500000
num_envs: 32
iters_per_chunk: 2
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
cutoff: 30.0
goal_noise: 2.0
vq_buffer_size: 10000
beta: -3.0
kappa: 0.002
# ours (session 11): landmarks are stored real observations, one per code (Config.stored_landmarks)
stored_landmarks: 1.0
