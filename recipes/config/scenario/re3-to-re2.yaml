# re3-to-re2: paper Appendix B.3 (Pendulum tasks table + shared table). Source re3, target re2.
id: re3-to-re2
source: re3
target: re2
lambda_disc: 50.0
lambda_gen: 1.0
model_batch_size: 64
model_train_num: 100
rl_train_num: 2000
lambda_recon: 0.5
lambda_fcon: 1.0
lambda_gp: 10.0
alpha: 0.5
lambda_label_seq_source: 10.0
lambda_label_seq_target: 1.0e-3
lambda_label_frame: 10.0
model_lr: 1.0e-3
gp_scaled_by_disc: true    # GP inside lambda_disc (main text 4.1): the critics stay near 1-Lipschitz; false = Eq. A.1 / the authors' code, whose critics diverged in the study (docs/stability.md)
