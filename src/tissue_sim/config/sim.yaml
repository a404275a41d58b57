# Parameters of tissue-sim; load with: tissue-sim --ros-args --params-file src/tissue_sim/config/sim.yaml
tissue_sim:
  ros__parameters:
    seed: 0                 # episode k is the same initial state for the same seed
    scenario: paper         # paper | beyond_edge
    num_observed: 40        # vertices observed per step
    noise_std: 0.02         # Gaussian noise on observed coordinates
    pulls_per_episode: 0    # 0 = unlimited; the runner sets it to its `steps`
    first_episode: 0
    grasp_tolerance: 0.05   # a grasp farther than this from every vertex is off the sheet
    max_displacement: 0.30  # longest pull accepted
    frame_id: tissue
    # Sensor faults (docs/interfaces.md), each drawn from its own seeded stream; 0 = none.
    outlier_share: 0.0      # share of points moved to uniform random positions in the workspace
    swap_share: 0.0         # share of points carrying a random unobserved vertex's index
    blind_probability: 0.0  # probability that a step's observation has no points
