# hopper-to-walker: paper Appendix B.3 (MuJoCo tasks table + shared table). Source hopper, target walker.
id: hopper-to-walker
source: hopper
target: walker
lambda_disc: 0.02
lambda_gen: 0.05
model_batch_size: 64
model_train_num: 50
rl_train_num: 1000
lambda_recon: 0.5
lambda_fcon: 1.0
lambda_gp: 10.0
alpha: 0.5
lambda_label_seq_source: 10.0
lambda_label_seq_target: 1.0e-3
lambda_label_frame: 10.0
model_lr: 1.0e-3
gp_scaled_by_disc: true    # GP inside lambda_disc (main text 4.1): the critics stay near 1-Lipschitz; false = Eq. A.1 / the authors' code, whose critics diverged in the study (docs/stability.md)
