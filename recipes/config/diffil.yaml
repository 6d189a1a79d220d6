# DIFF-IL run (paper Algorithm 1). Compose: scenario=<id> budget=quick|paper|smoke; override
# any key, e.g. `python recipes/diffil.py scenario=pend-to-cs method=no_frame_label seed=1`.
defaults:
  - diffil_schema
  - scenario: cs-to-pend
  - budget: quick
  - _self_
  - override hydra/job_logging: stdout

method: diffil            # diffil | no_seq_wgan | no_frame_label | seq_only (ablations) |
                          # d3il | degail | gwil | tpil (Table 1's comparison methods; their own keys:
                          # d3il.*, degail.*, gwil.*, tpil.*, documented in torchrl_diffil/trainers/learners/)
                          # | oracle_sac (SAC on the true target reward: the upper line)
seed: 0
device: cpu               # cpu | cuda
critic_steps_per_generator_step: 5   # the paper's 5:1 critic:generator ratio (n = 5)
rl_batch_size: 256
reconstruction_scale: 65536.0  # image error x 256^2: a squared error on the 0-255 scale, as the authors' code
                          # computes it (1: plain MSE, under which the term barely reaches the encoder; docs/stability.md)
lambda_label_seq_target_random: null  # B^TR rows' weight in Eq. A.4's target term; null: the paper's lambda^T for every target row; 0.01: the authors' code's B^TR:B^TL ratio of 10 (a study variant, docs/stability.md)
critic_rows: domains     # rows the WGAN critics compare: domains (B^SE+B^SR vs B^TR+B^TL, paper 4.1) or random (B^SR vs B^TR only; a study variant, docs/stability.md)
sac_lr: 1.0e-3            # the paper's shared table ("Optimizer 1e-3"); the study's runs use it (docs/stability.md)
sac_alpha_init: 1.0       # SAC's initial entropy weight (torchrl's default 1.0)
gamma: 0.99
tau: 0.005
reward_frame_index: next  # F_f sees o_{t+1} (main text) | current (o_t, appendix)
out_dir: runs/diffil/${scenario.id}/${method}/seed${seed}
data_dir: null            # null: $TORCHRL_DIFFIL_DATA or ~/.cache/torchrl_diffil/datasets
logger: csv               # csv | wandb (offline works: WANDB_MODE=offline) | none
resume: false
progress: true
channels_last: true       # CNN memory format: same numbers, faster on CPU
bf16: false               # bf16 autocast for the CNNs: true | false | auto (true where the CPU/GPU has native
                          # bf16 kernels; changes numerics slightly; the run's config.yaml records the choice)
threads_model: 2
threads_rl: 1
on_nan: stop              # stop | skip
reward_batchnorm: recalibrated  # label-net BatchNorm statistics for the reward: recalibrated on the current
                          # features each epoch | running (torch's EMA, which lagged the features; docs/stability.md)
batchnorm_recalibration_batches: 4   # recalibrated: model batches of all four buffers the statistics come from
batchnorm_eps: 1.0e-5     # the critics' and label nets' input BatchNorm: torch's defaults; the authors'
batchnorm_momentum: 0.1   # Keras layers use eps 1e-3 and momentum 0.99 (= 0.01 here); docs/stability.md
health_grad_every: 5      # every n epochs: gradient norm each loss term sends into the encoder (0: off)
envs: null                # your own envs (torchrl_diffil.envs.register_envs entries, or a YAML file of them),
                          # registered before the scenario is checked: see the README, "bring your own domain pair"

hydra:
  output_subdir: null     # the run writes its own config.yaml into out_dir
  run:
    dir: .
  sweep:
    dir: runs/multirun
    subdir: ${scenario.id}/${method}/seed${seed}
  job:
    chdir: false
