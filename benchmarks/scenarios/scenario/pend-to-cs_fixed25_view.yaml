# pend-to-cs with the cartpole on a fixed 2.5 m view (benchmarks/scenarios/cs_fixed25_envs.yaml): the
# paper's pend-to-cs hyperparameters (recipes/config/scenario/pend-to-cs.yaml), only the target's camera differs.
# pend-to-cs's per-scenario DIFF-IL setting (B^TR weight 10, trainers/config.py) is keyed on its id:
# give it on the command line, diffil.lambda_label_seq_target_random=10.
defaults:
  - pend-to-cs
  - _self_
id: pend-to-cs_fixed25_view
target: cs_fixed25
