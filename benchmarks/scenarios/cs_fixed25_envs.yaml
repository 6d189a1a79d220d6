# A screen of the reliability issue (docs/notes/2026-12-25-fixed-view-screen.md): the cartpole on a
# fixed camera with D3IL's 2.5 m span (cs_d3il_envs.yaml without its cart-following), so the pole
# fills 40 % of the width as on today's `cs`, and a cart that drifts from the centre moves the pole
# across the frame (and out of it beyond ~1.2 m), where the pendulum source's pivot never goes.
# Today's `cs` follows the cart, so its learned reward cannot see the drift (docs/learning/analysis).
# Same physics, task, size and expert as cs. Run from the repository root:
#   .venv/bin/python recipes/diffil.py --config-dir benchmarks/scenarios scenario=pend-to-cs_fixed25_view \
#       envs=benchmarks/scenarios/cs_fixed25_envs.yaml diffil.lambda_label_seq_target_random=10 \
#       budget=paper out_dir=runs/learning/pend-to-cs_fixed25_view/diffil/seed0
envs:
  - id: cs_fixed25
    name: CS (fixed 2.5 m view)
    dm_control: {domain: cartpole, task: swingup}
    state_dim: 5
    action_dim: 1
    image_size: 32
    expert_episode_length: 1000
    random_episode_length: 200
    family: pendulum
    # span 2.485 m, as cs_d3il's; distance = span / (2 tan 22.5 deg)
    camera: {lookat: [0.0, 0.0, 1.0], distance: 3.0, azimuth: 90.0, elevation: 0.0}
    visual_radii: {pole_1: 0.08}
    expert: torchrl_diffil/experts/cs.pt
