# pend-to-cs with the cart-centred cartpole (benchmarks/scenarios/cs_track_envs.yaml): the paper's
# pend-to-cs hyperparameters (recipes/config/scenario/pend-to-cs.yaml), only the target's camera differs.
defaults:
  - pend-to-cs
  - _self_
id: pend-to-cs_track_view
target: cs_track
