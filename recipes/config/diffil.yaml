# DIFF-IL run (paper Algorithm 1). Compose: scenario=<id> budget=quick|paper|smoke; override
# any key, e.g. `python recipes/diffil.py scenario=pend-to-cs method=no_frame_label seed=1`.
# Every key and its default is in the schema (torchrl_diffil/trainers/config.py, DIFFILRunConfig:
# sac.*, diffil.*, tpil.*, degail.*, d3il.*, gwil.*, each documented where it is defined); this
# file sets only what differs from it. `python recipes/diffil.py --cfg job` prints the whole config.
defaults:
  - diffil_schema
  - scenario: idp-to-ip   # balances within the quick budget (the pipeline and SAC, not imitation: docs/learning/runs.md)
  - budget: quick
  - _self_
  - override hydra/job_logging: stdout

# method: diffil | no_seq_wgan | no_frame_label | seq_only (ablations; their settings: diffil.*) |
#   d3il | degail | gwil | tpil (Table 1's comparison methods; their settings: d3il.*, degail.*, gwil.*,
#   tpil.*) | oracle_sac (SAC on the true target reward: the upper line) | constant_reward (SAC on a
#   reward of 1 per step: the survival-bias control)
out_dir: runs/diffil/${scenario.id}/${method}/seed${seed}

hydra:
  output_subdir: null     # the run writes its own config.yaml into out_dir
  run:
    dir: .
  sweep:
    dir: runs/multirun
    subdir: ${scenario.id}/${method}/seed${seed}
  job:
    chdir: false
