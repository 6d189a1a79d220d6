# A screen of the stability study (docs/notes/2026-12-18-stability-study.md): the cartpole seen by a camera that follows
# the cart, so the pole's pivot stays centred as the pendulum's does (the paper's "DMC Pendulums fix
# one end of the pole to a central pivot"). Same physics, task, size and expert as cs; only the
# camera differs (cs until its rendering revision 2: a fixed camera, 3.8 m span; since: D3IL's view).
# Run from the repository root (the expert path is relative to it):
#   .venv/bin/python recipes/diffil.py --config-dir benchmarks/scenarios scenario=pend-to-cs_track_view \
#       envs=benchmarks/scenarios/cs_track_envs.yaml budget=paper out_dir=runs/learning/pend-to-cs_track_view/diffil_stable/seed0
envs:
  - id: cs_track
    name: CS (cart-centred camera)
    dm_control: {domain: cartpole, task: swingup}
    state_dim: 5
    action_dim: 1
    image_size: 32
    expert_episode_length: 1000
    random_episode_length: 200
    family: pendulum
    camera: {lookat: [0.0, 0.0, 1.0], distance: 4.587, azimuth: 90.0, elevation: 0.0, track_body: cart}
    visual_radii: {pole_1: 0.08}
    expert: torchrl_diffil/experts/cs.pt
