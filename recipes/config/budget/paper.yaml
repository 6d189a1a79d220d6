# The paper's buffers (Appendix B.1: 50K each, B^TL initialised with random transitions and
# refreshed by 1,000 learner transitions per epoch); 300 epochs (D3IL's budget for the DMC
# pendulum family). Hours to days on 2 CPU cores: run it in the background, it resumes.
name: paper
epochs: 300
dataset_size: 50000
tl_buffer_size: 50000
tl_init_size: 50000
env_steps_per_epoch: 1000
eval_every: 1
eval_episodes: 1
final_eval_every: 10      # every this many epochs (and at the end): the policy's mean over
final_eval_episodes: 10    # this many deterministic episodes, beside the running last-10 mean
health_expert_steps: 2000   # target-expert steps the learned reward scores each epoch ("reward exploited" check, evaluation only; 0: off)
eval_episode_steps: 0      # 0: the target's whole episode, as the paper evaluates
