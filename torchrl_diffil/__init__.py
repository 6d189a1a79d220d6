"""torchrl_diffil: DIFF-IL (ICML 2025) cross-domain imitation learning from pixels, on TorchRL.

Importing the package (or any of its subpackages) changes neither ``os.environ`` nor the
behaviour of torch / tensordict / torchrl. Scripts that want the settings the recipes run
with (headless ``MUJOCO_GL=egl``, single-threaded software rendering) call
:func:`torchrl_diffil.runtime.use_recipe_defaults` first.
"""
__version__ = "0.1.0"
