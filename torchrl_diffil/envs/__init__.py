"""The paper's ten environments and fourteen scenarios (Appendix B.2, Table 1), and your own
environments by registration (:func:`register_env`, :func:`register_envs`)."""
from .paper import RENDER_REVISIONS, changed_renderings, make_backend, render_revision  # noqa: F401
from .registration import (  # noqa: F401
    ENV_ENTRY_KEYS, ENV_ID_PATTERN, EnvRegistrationError, backend_from_description, changed_registrations,
    load_envs_file, register_env, register_envs, registered_description, registered_env_ids, registered_expert,
    unregister_env,
)
from .registry import find_transform, make_env, same_rendering  # noqa: F401
from .backends import (  # noqa: F401
    DEFAULT_CAMERA_REVISION, REACHER_TARGETS, Camera, DMControlTask, GymnasiumTask, PhysicsInstability, default_camera, reacher_mjcf,
)
from .core import MujocoTaskEnv  # noqa: F401
from .specs import (  # noqa: F401
    ALL_SCENARIOS, ENV_SPECS, FAMILIES, PAPER_ENV_IDS, SANITY_SCENARIOS, SCENARIOS, EnvSpec, check_env_id,
    check_scenario_id,
)
