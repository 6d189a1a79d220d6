# The main job's default: a few epochs with small datasets (what they cost and show on the
# default scenario: docs/learning/runs.md). Per-epoch work (model steps, SAC updates, env
# steps) stays at the scenario's paper settings.
name: quick
epochs: 12
dataset_size: 10000
tl_buffer_size: 50000
tl_init_size: 5000
env_steps_per_epoch: 1000
eval_every: 1
eval_episodes: 2
final_eval_every: 6      # every this many epochs (and at the end): the policy's mean over
final_eval_episodes: 10    # this many deterministic episodes, beside the running last-10 mean
health_expert_steps: 1000   # target-expert steps the learned reward scores each epoch ("reward exploited" check, evaluation only; 0: off)
eval_episode_steps: 0      # 0: the target's whole episode, as the paper evaluates
