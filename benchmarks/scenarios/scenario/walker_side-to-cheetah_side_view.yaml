# walker-to-cheetah seen by the side cameras of benchmarks/scenarios/mujoco_views_envs.yaml: the paper's
# walker-to-cheetah hyperparameters (recipes/config/scenario/walker-to-cheetah.yaml), only the cameras differ.
defaults:
  - walker-to-cheetah
  - _self_
id: walker_side-to-cheetah_side_view
source: walker_side
target: cheetah_side
