# The view screen of the MuJoCo issue: walker and cheetah with the paper's physics, velocity
# reward (Appendix B.2), 64 px frames, limbs thickened and expert as the paper envs, seen by
# cameras that follow the body (benchmarks/view_screen.py: today's fixed views show the agent in
# 0.2-0.6 % of the frame, these in 5-12 %):
#   *_side:   the model's own side camera (dm_control's `side`: mode trackcom, a fixed offset)
#   *_track3: our side camera following the torso's x, 3 m wide, at the fixed view's height
# Run from the repository root (the expert paths are relative to it), e.g.
#   .venv/bin/python recipes/diffil.py --config-dir benchmarks/scenarios scenario=walker_side-to-cheetah_side_view \
#       envs=benchmarks/scenarios/mujoco_views_envs.yaml budget=paper budget.epochs=30 bf16=auto threads_model=1 \
#       out_dir=runs/learning/walker_side-to-cheetah_side_view/diffil/seed0
envs:
  - id: walker_side
    name: Walker (model side camera)
    dm_control: {domain: walker, task: run, reward: horizontal_velocity}
    state_dim: 24
    action_dim: 6
    image_size: 64
    expert_episode_length: 200
    random_episode_length: 200
    family: mujoco
    camera: {name: side}
    visual_radii: {torso: 0.1, right_thigh: 0.1, right_leg: 0.1, right_foot: 0.1, left_thigh: 0.1, left_leg: 0.1, left_foot: 0.1}
    expert: torchrl_diffil/experts/walker.pt
  - id: cheetah_side
    name: Cheetah (model side camera)
    dm_control: {domain: cheetah, task: run, reward: forward_speed}
    state_dim: 17
    action_dim: 6
    image_size: 64
    expert_episode_length: 200
    random_episode_length: 200
    family: mujoco
    camera: {name: side}
    visual_radii: {torso: 0.1, head: 0.1, bthigh: 0.1, bshin: 0.1, bfoot: 0.1, fthigh: 0.1, fshin: 0.1, ffoot: 0.1}
    expert: torchrl_diffil/experts/cheetah.pt
  - id: walker_track3
    name: Walker (torso-tracking 3 m view)
    dm_control: {domain: walker, task: run, reward: horizontal_velocity}
    state_dim: 24
    action_dim: 6
    image_size: 64
    expert_episode_length: 200
    random_episode_length: 200
    family: mujoco
    # span 3 m = 2 * distance * tan(22.5 deg)
    camera: {lookat: [0.0, 0.0, 0.9], distance: 3.621, azimuth: 90.0, elevation: -8.0, track_body: torso}
    visual_radii: {torso: 0.1, right_thigh: 0.1, right_leg: 0.1, right_foot: 0.1, left_thigh: 0.1, left_leg: 0.1, left_foot: 0.1}
    expert: torchrl_diffil/experts/walker.pt
  - id: cheetah_track3
    name: Cheetah (torso-tracking 3 m view)
    dm_control: {domain: cheetah, task: run, reward: forward_speed}
    state_dim: 17
    action_dim: 6
    image_size: 64
    expert_episode_length: 200
    random_episode_length: 200
    family: mujoco
    camera: {lookat: [0.0, 0.0, 0.6], distance: 3.621, azimuth: 90.0, elevation: -8.0, track_body: torso}
    visual_radii: {torso: 0.1, head: 0.1, bthigh: 0.1, bshin: 0.1, bfoot: 0.1, fthigh: 0.1, fshin: 0.1, ffoot: 0.1}
    expert: torchrl_diffil/experts/cheetah.pt
