# A screen of the stability study (docs/notes/2026-12-18-stability-study.md): the cartpole as D3IL's environment code
# (sunghochoi122/D3IL, envs/envs.py, DMCartPoleSwingUpEnv, which the DIFF-IL paper's DMC tasks
# follow) renders it: the camera follows the cart (track_camera=True there) and shows a 2.5 m span
# (dm_control's "fixed" camera 4 m away, a 64 px render cropped to its central 48 px), so the
# pole fills the same share of the frame (40 %) as the pendulum's does in its view.
# Same physics, task, size and expert as cs; the paper env cs renders so too since its rendering
# revision 2 (envs/registry.py: pixel-identical frames), it was a fixed 3.8 m view before.
# Run from the repository root (the expert path is relative to it):
#   .venv/bin/python recipes/diffil.py --config-dir benchmarks/scenarios scenario=pend-to-cs_d3il_view \
#       envs=benchmarks/scenarios/cs_d3il_envs.yaml budget=paper out_dir=runs/learning/pend-to-cs_d3il_view/diffil_stable/seed0
envs:
  - id: cs_d3il
    name: CS (D3IL's view)
    dm_control: {domain: cartpole, task: swingup}
    state_dim: 5
    action_dim: 1
    image_size: 32
    expert_episode_length: 1000
    random_episode_length: 200
    family: pendulum
    # span 2.485 m = 2 * 4 m * tan(22.5 deg) * 48/64; distance = span / (2 tan 22.5 deg)
    camera: {lookat: [0.0, 0.0, 1.0], distance: 3.0, azimuth: 90.0, elevation: 0.0, track_body: cart}
    visual_radii: {pole_1: 0.08}
    expert: torchrl_diffil/experts/cs.pt
