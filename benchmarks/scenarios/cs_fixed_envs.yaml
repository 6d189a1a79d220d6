# The cartpole as the paper env `cs` rendered it until its rendering revision 2 (envs/registry.py,
# RENDER_REVISIONS): a fixed camera with a 3.8 m span, centred on the rail. The pend-to-cs and
# cs-to-pend runs of the stability study made before that revision used this view; register it to
# reproduce them (docs/notes/2026-12-18-stability-study.md, "D3IL's view, measured"):
#   .venv/bin/python recipes/diffil.py --config-dir benchmarks/scenarios scenario=pend-to-cs_fixed_view \
#       envs=benchmarks/scenarios/cs_fixed_envs.yaml budget=paper out_dir=runs/learning/pend-to-cs_fixed_view/diffil_stable/seed0
envs:
  - id: cs_fixed
    name: CS (fixed camera)
    dm_control: {domain: cartpole, task: swingup}
    state_dim: 5
    action_dim: 1
    image_size: 32
    expert_episode_length: 1000
    random_episode_length: 200
    family: pendulum
    # span 3.8 m: distance = 3.8 / (2 tan 22.5 deg)
    camera: {lookat: [0.0, 0.0, 1.0], distance: 4.587, azimuth: 90.0, elevation: 0.0}
    visual_radii: {pole_1: 0.08}
    expert: torchrl_diffil/experts/cs.pt
