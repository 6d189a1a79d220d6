# For tests: one tiny epoch.
name: smoke
epochs: 1
dataset_size: 300
tl_buffer_size: 1000
tl_init_size: 200
env_steps_per_epoch: 50
eval_every: 1
eval_episodes: 1
final_eval_every: 1      # every this many epochs (and at the end): the policy's mean over
final_eval_episodes: 1    # this many deterministic episodes, beside the running last-10 mean
health_expert_steps: 300   # target-expert steps the learned reward scores each epoch ("reward exploited" check, evaluation only; 0: off)
eval_episode_steps: 100     # evaluation episodes cut to 100 steps: a smoke run checks the plumbing, not the return
