# Issue 14's learning run: a user scenario kept outside the package (hydra --config-dir), the
# README's shifted pendulum pair. No hyperparameters: they are inherited from the pend family.
id: pend-to-pend_brg
source: pend
target: pend
target_shifts: [{colour: brg}]
