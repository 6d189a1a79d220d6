"""The paper's ten environments and fourteen scenarios (Appendix B.2, Table 1)."""
from .registry import find_transform, make_backend, make_env  # noqa: F401
from .backends import REACHER_TARGETS, Camera, PhysicsInstability, reacher_mjcf  # noqa: F401
from .core import MujocoTaskEnv  # noqa: F401
from .specs import ALL_SCENARIOS, ENV_SPECS, SANITY_SCENARIOS, SCENARIOS, EnvSpec, check_env_id, check_scenario_id  # noqa: F401
