# walker-to-cheetah seen by the track3 cameras of benchmarks/scenarios/mujoco_views_envs.yaml: the paper's
# walker-to-cheetah hyperparameters (recipes/config/scenario/walker-to-cheetah.yaml), only the cameras differ.
defaults:
  - walker-to-cheetah
  - _self_
id: walker_track3-to-cheetah_track3_view
source: walker_track3
target: cheetah_track3
