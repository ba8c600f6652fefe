# PointNMaze-Viz with the flags that took it to its goal on an H100 (session 52: seed 1's
# success_any >= 0.9 on the agent of 118.4k env steps, 1.00 at 14 of the 15 evaluations to
# 166.4k; seed 0's on the agent of 99.2k, not held: >= 0.9 at 4 of 31 evaluations to 198.4k;
# benchmarks/results/pointnmaze_viz_h100_session52_seed{0,1}_explore1_resample/). They are
# PointSpiralMaze-Viz-explore's keys plus the VQ codes' resampling, which that preset's base
# already has. Every key below departs from the paper (README, "Choices"); PointNMaze-Viz.yaml
# keeps the paper's values. Two seeds on one card: a recipe measured, not a claim about every
# seed.
base: PointNMaze-Viz
# alpha's KDE on the images' underlying states (privileged, read by alpha alone), with the state
# envs' Eq. 6 values: the latent KL does not read coverage on -Viz images
# (benchmarks/results/kde_calibration_pointn_viz_cpu.md)
kde_space: state
beta: -20.0
kappa: 1.0
kde_bandwidth: 0.2
# convolutions in bfloat16 (session 38: the two updates 1.23x / 1.26x faster on an H100)
conv_dtype: bfloat16
# curriculum-goal noise 4 (Point3WayMaze's lever, session 35; the paper's -Viz table: none)
goal_noise: 4.0
# each graph edge costs 1 on top of the critic's distance (sessions 46-47, on the spiral)
graph_hop_cost: 1.0
# Eq. 5's top-k by geodesic: 5 of the landmarks, the frontier (session 47)
top_k: 5
# every training episode acts at random once it has reached its goal (sessions 47-48)
explore_after_reach: 1.0
# resample the unused VQ codes after every 100 VQ updates (PointSpiralMaze-Viz's since session
# 43; on this ego view at batch 128 the GPU run kept 62-74 codes active either way, session 51)
vq_resample_every: 100
