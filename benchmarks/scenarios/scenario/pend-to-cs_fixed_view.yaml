# pend-to-cs with the cartpole's earlier fixed view (benchmarks/scenarios/cs_fixed_envs.yaml): the
# paper's pend-to-cs hyperparameters (recipes/config/scenario/pend-to-cs.yaml), only the target's camera differs.
defaults:
  - pend-to-cs
  - _self_
id: pend-to-cs_fixed_view
target: cs_fixed
