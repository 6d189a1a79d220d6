"""The imitation methods as the epoch loop runs them (:class:`~.base.ImitationLearner`).

:func:`learner_class` gives the learner class of ``cfg.method`` (its family is
:attr:`~torchrl_diffil.objectives.MethodSpec.learner` in the methods registry).
"""
from __future__ import annotations

from ...objectives.methods import METHODS
from .base import ImitationLearner, LossCheck, step_optimizers
from .d3il import D3ILConfig, D3ILLearner
from .degail import DeGAILConfig, DeGAILLearner
from .diffil import build_models_and_losses, DIFFILConfig, DIFFILLearner
from .gwil import GWILConfig, GWILLearner
from .oracle import ConstantRewardLearner, OracleSACLearner
from .tpil import TPILConfig, TPILLearner

__all__ = ["ImitationLearner", "LossCheck", "step_optimizers", "learner_class", "LEARNERS", "build_models_and_losses",
           "DIFFILLearner", "OracleSACLearner", "ConstantRewardLearner", "TPILLearner", "DeGAILLearner", "D3ILLearner", "GWILLearner",
           "DIFFILConfig", "TPILConfig", "DeGAILConfig", "D3ILConfig", "GWILConfig"]

#: learner family (``MethodSpec.learner``) -> class
LEARNERS = {
    "diffil": DIFFILLearner,
    "oracle_sac": OracleSACLearner,
    "constant_reward": ConstantRewardLearner,
    "tpil": TPILLearner,
    "degail": DeGAILLearner,
    "d3il": D3ILLearner,
    "gwil": GWILLearner,
}


def learner_class(method: str) -> type[ImitationLearner]:
    """The learner class of a registered method name."""
    return LEARNERS[METHODS[method].learner]
