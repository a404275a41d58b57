# The graph's parameters, one block per node (ROS 2 params-file format): only what differs from
# the nodes' own defaults, and the run's shape. tissue-graph gives the other nodes the values
# they must share with the runner (seed, scenario; the estimator the simulator's noise_std), so
# the nodes always agree; the episode's shape is the runner's, which sets the simulator's
# pulls_per_episode and frames_per_step itself. Its flags override these.
tissue_sim:
  ros__parameters: {}
tissue_estimator:
  ros__parameters:
    method: learned
tissue_planner:
  ros__parameters:
    # The paper's search (the study's main conditions); the node's own default is larger
    # (1000 x 32 x 32, docs/planner.md).
    num_candidates: 200
    num_samples: 16
    top_k: 16
tissue_runner:
  ros__parameters:
    episodes: 200
    steps: 1
    seed: 0
    scenario: paper
