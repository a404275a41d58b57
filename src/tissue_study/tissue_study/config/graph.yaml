# The graph's parameters, one block per node (ROS 2 params-file format). tissue-graph fills in
# the shared values (seed, scenario, steps) so the nodes always agree; its flags override these.
tissue_sim:
  ros__parameters:
    seed: 0
    scenario: paper
    num_observed: 40
    noise_std: 0.02
tissue_estimator:
  ros__parameters:
    method: learned
    scenario: paper
tissue_planner:
  ros__parameters:
    # The paper's search (the study's main conditions); the node's own default is larger
    # (1000 x 32 x 32, docs/planner.md).
    num_candidates: 200
    num_samples: 16
    top_k: 16
    seed: 0
tissue_runner:
  ros__parameters:
    episodes: 200
    steps: 1
    seed: 0
    scenario: paper
    step_timeout: 10.0
