# An example params file for tissue-sim: it sets only what differs from the node's defaults
# (docs/sheet-world.md lists every parameter with its default; a real study's graph sets its own,
# src/tissue_study/tissue_study/config/graph.yaml). Load it with:
#   tissue-sim --ros-args --params-file src/tissue_sim/config/sim.yaml
tissue_sim:
  ros__parameters:
    seed: 7                 # another draw of the episodes: episode k is one state per seed
