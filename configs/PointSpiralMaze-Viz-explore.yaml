# PointSpiralMaze-Viz with the flags that took it to its goal on an H100 (session 48: seeds 2 and
# 3, success_any >= 0.9 on the agents of 40k and 88k env steps, held to 120k;
# benchmarks/results/pointspiralmaze_viz_h100_session48_seed2_explore1/, ..._seed3_explore1/).
# Every key below departs from the paper (README, "Choices"); PointSpiralMaze-Viz.yaml keeps the
# paper's values of these keys. Two seeds on one card: a recipe measured, not a claim about
# every seed. Sessions 48-49 ran at landmark_min_separation 0, the default then (seeds 0 and 1
# did not reach the goal by 120k / 104k); since session 50 the default -1 keeps every landmark
# in the graph (the paper's Alg. 2), and with it seed 1 reached the goal at 88k, seed 0 not by
# 88k (README, Results).
base: PointSpiralMaze-Viz
# alpha's KDE on the images' underlying states (privileged, read by alpha alone), with the state
# envs' Eq. 6 values: the latent KL does not read coverage on -Viz images
# (benchmarks/results/kde_calibration_point*_viz_cpu.md)
kde_space: state
beta: -20.0
kappa: 1.0
kde_bandwidth: 0.2
# convolutions in bfloat16 (session 38: the two updates 1.23x / 1.26x faster on an H100)
conv_dtype: bfloat16
# curriculum-goal noise 4 (Point3WayMaze's lever, session 35; the paper's -Viz table: none)
goal_noise: 4.0
# each graph edge costs 1 on top of the critic's distance (sessions 46-47: at 0, chains of
# near pairs read ~0 steps, and the graph's geodesics from the start shrink)
graph_hop_cost: 1.0
# Eq. 5's top-k by geodesic: 5 of the landmarks, the frontier (session 47)
top_k: 5
# every training episode acts at random once it has reached its goal (session 47/48: the
# policy could not read goal images beyond the visited region, and episodes sat at the
# reached goal)
explore_after_reach: 1.0
