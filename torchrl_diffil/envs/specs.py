"""The paper's environment table and its fourteen scenarios.

Source: paper Appendix B.2, Table "State, action, and image sizes used in the experiments
section" (``app:tab_envdim``) and Table 1 (``tab:perform``) for the scenario list.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["EnvSpec", "ENV_SPECS", "SCENARIOS", "PAPER_RESULTS", "check_env_id", "check_scenario_id"]


@dataclass(frozen=True)
class EnvSpec:
    """Sizes of one environment, exactly as the paper's table gives them.

    Attributes:
        name: the paper's abbreviation (``"IP"``, ``"Cheetah"``, ...).
        state_dim: dimension of the true low-dimensional state (what SAC sees).
        action_dim: dimension of the action.
        image_size: side of the square RGB frame, in pixels.
        expert_episode_length: ``H`` of expert and learner episodes.
        random_episode_length: ``H`` of random-policy episodes.
        family: ``"pendulum"`` or ``"mujoco"`` (the paper's two task groups).
    """

    name: str
    state_dim: int
    action_dim: int
    image_size: int
    expert_episode_length: int
    random_episode_length: int
    family: str

    def episode_length(self, kind: str | int) -> int:
        """Episode length for ``kind`` in ``{"expert", "learner", "random"}`` or an explicit int."""
        if isinstance(kind, int) and not isinstance(kind, bool):
            if kind <= 0:
                raise ValueError(f"episode length must be positive, got {kind}")
            return kind
        if kind in ("expert", "learner"):
            return self.expert_episode_length
        if kind == "random":
            return self.random_episode_length
        raise ValueError(
            f"unknown episode kind {kind!r}: expected 'expert', 'learner', 'random' or a positive int"
        )


ENV_SPECS: dict[str, EnvSpec] = {
    "ip": EnvSpec("IP", 4, 1, 32, 1000, 50, "pendulum"),
    "idp": EnvSpec("IDP", 11, 1, 32, 1000, 50, "pendulum"),
    "re2": EnvSpec("RE2", 11, 2, 48, 50, 50, "pendulum"),
    "re3": EnvSpec("RE3", 14, 3, 48, 50, 50, "pendulum"),
    "pend": EnvSpec("Pend", 3, 1, 32, 1000, 200, "pendulum"),
    "cs": EnvSpec("CS", 5, 1, 32, 1000, 200, "pendulum"),
    "acrobot": EnvSpec("Acrobot", 6, 1, 32, 1000, 200, "pendulum"),
    "cheetah": EnvSpec("Cheetah", 17, 6, 64, 200, 200, "mujoco"),
    "walker": EnvSpec("Walker", 24, 6, 64, 200, 200, "mujoco"),
    "hopper": EnvSpec("Hopper", 15, 4, 64, 200, 200, "mujoco"),
}

#: scenario id ``"<source>-to-<target>"`` -> (source env id, target env id), Table 1 order.
SCENARIOS: dict[str, tuple[str, str]] = {
    f"{s}-to-{t}": (s, t)
    for s, t in [
        ("ip", "idp"), ("idp", "ip"), ("re3", "re2"), ("re2", "re3"),
        ("pend", "cs"), ("pend", "acrobot"), ("cs", "pend"), ("cs", "acrobot"),
        ("cheetah", "walker"), ("cheetah", "hopper"), ("walker", "cheetah"),
        ("walker", "hopper"), ("hopper", "walker"), ("hopper", "cheetah"),
    ]
}

#: Same-domain sanity scenarios (not in the paper): source = target, so a learner that fails here
#: points at the imitation pipeline, one that succeeds here but not cross-domain at the domain
#: adaptation (issue "recipe"). Their YAMLs reuse a Table-1 scenario's hyperparameters.
SANITY_SCENARIOS: dict[str, tuple[str, str]] = {"pend-to-pend": ("pend", "pend")}

#: every scenario the recipe accepts: Table 1's, then the sanity ones
ALL_SCENARIOS: dict[str, tuple[str, str]] = {**SCENARIOS, **SANITY_SCENARIOS}

#: Table 1 of the paper: scenario -> method -> (mean, std) of the final return.
PAPER_RESULTS: dict[str, dict[str, tuple[float, float]]] = {
    "ip-to-idp": {"diffil": (9358.51, 0.8558), "d3il": (9300.23, 271.39), "degail": (479.40, 173.06), "gwil": (461.79, 64.80), "tpil": (174.52, 52.30)},
    "idp-to-ip": {"diffil": (1000.00, 0.00), "d3il": (1000.00, 0.0), "degail": (27.00, 192.64), "gwil": (417.03, 60.00), "tpil": (11.07, 5.84)},
    "re3-to-re2": {"diffil": (-3.33, 0.80), "d3il": (-3.16, 0.73), "degail": (-6.43, 0.70), "gwil": (-11.57, 0.30), "tpil": (-9.71, 1.93)},
    "re2-to-re3": {"diffil": (-2.27, 0.56), "d3il": (-3.99, 1.35), "degail": (-10.05, 1.24), "gwil": (-9.84, 0.12), "tpil": (-10.09, 1.91)},
    "pend-to-cs": {"diffil": (739.51, 48.54), "d3il": (528.54, 106.55), "degail": (1.65, 1.02), "gwil": (0.00, 0.21), "tpil": (4.70, 14.56)},
    "pend-to-acrobot": {"diffil": (128.24, 40.58), "d3il": (62.51, 28.67), "degail": (3.96, 3.16), "gwil": (6.52, 6.46), "tpil": (3.77, 4.52)},
    "cs-to-pend": {"diffil": (803.50, 46.00), "d3il": (646.81, 127.35), "degail": (5.99, 17.48), "gwil": (0.21, 0.74), "tpil": (85.82, 165.01)},
    "cs-to-acrobot": {"diffil": (64.86, 25.79), "d3il": (53.97, 30.36), "degail": (2.66, 2.42), "gwil": (6.83, 7.81), "tpil": (0.54, 1.21)},
    "cheetah-to-walker": {"diffil": (2.84, 0.38), "d3il": (0.12, 0.07), "degail": (0.00, 0.00), "gwil": (-0.06, 0.06), "tpil": (0.00, 0.00)},
    "cheetah-to-hopper": {"diffil": (1.14, 0.19), "d3il": (0.16, 0.04), "degail": (-0.07, 0.07), "gwil": (-0.02, 0.04), "tpil": (0.02, 0.03)},
    "walker-to-cheetah": {"diffil": (4.54, 0.86), "d3il": (2.78, 0.61), "degail": (0.06, 0.13), "gwil": (-0.51, 0.13), "tpil": (1.38, 0.24)},
    "walker-to-hopper": {"diffil": (1.04, 0.28), "d3il": (0.68, 0.11), "degail": (0.00, 0.01), "gwil": (0.00, 0.03), "tpil": (0.00, 0.03)},
    "hopper-to-walker": {"diffil": (2.01, 0.19), "d3il": (-0.06, 0.02), "degail": (0.00, 0.01), "gwil": (-0.03, 0.05), "tpil": (0.00, 0.01)},
    "hopper-to-cheetah": {"diffil": (2.32, 0.58), "d3il": (0.22, 0.22), "degail": (0.50, 0.37), "gwil": (0.33, 0.35), "tpil": (0.00, 0.00)},
}


def _check(kind: str, key: str, valid) -> str:
    if not isinstance(key, str) or key.lower() not in valid:
        raise KeyError(f"unknown {kind} {key!r}; valid {kind}s are: {', '.join(valid)}")
    return key.lower()


def check_env_id(env_id: str) -> str:
    """Return the normalised env id, or raise ``KeyError`` listing the valid ids."""
    return _check("env id", env_id, ENV_SPECS)


def check_scenario_id(scenario_id: str) -> str:
    """Return the normalised scenario id, or raise ``KeyError`` listing the valid ids."""
    return _check("scenario id", scenario_id, ALL_SCENARIOS)
