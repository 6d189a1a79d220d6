# pend-to-pend: same-domain SANITY run (not in Table 1): source = target = pend, with cs-to-pend's
# hyperparameters (paper Appendix B.3). Separates imitation bugs from domain-adaptation ones.
id: pend-to-pend
source: pend
target: pend
lambda_disc: 50.0
lambda_gen: 0.5
model_batch_size: 128
model_train_num: 100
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
