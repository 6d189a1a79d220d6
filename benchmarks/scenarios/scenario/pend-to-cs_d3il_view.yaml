# pend-to-cs with the cartpole as D3IL renders it (benchmarks/scenarios/cs_d3il_envs.yaml): the paper's
# pend-to-cs hyperparameters (recipes/config/scenario/pend-to-cs.yaml), only the target's camera differs.
defaults:
  - pend-to-cs
  - _self_
id: pend-to-cs_d3il_view
target: cs_d3il
