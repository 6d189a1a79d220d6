"""A TorchRL environment over a physics back-end (state, action, true reward, done flags)."""
from __future__ import annotations

import logging

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .backends import Backend, PhysicsInstability

__all__ = ["MujocoTaskEnv"]

log = logging.getLogger(__name__)


class MujocoTaskEnv(EnvBase):
    """TorchRL env stepping a :class:`~torchrl_diffil.envs.backends.Backend`.

    Keys: ``"observation"`` (float32 true state), ``"action"``, ``("next", "reward")``
    (the true task reward, shape ``[1]``), ``"done"`` / ``"terminated"`` / ``"truncated"``.
    Pixels and frame sequences are added by transforms (see :func:`make_env`); episode length
    limits by TorchRL's ``StepCounter``.

    A diverging simulation (dm_control ``PhysicsError``, non-finite state) ends the episode as
    *truncated* instead of crashing the run; ``physics_failures`` counts such episodes.

    ``device=None`` (default): device-less tensordicts, the cheap choice on CPU (tensordicts
    that carry a device pay a check per entry and step, docs/measurements.md); pass a device
    to get tensors there.

    Seeding: :meth:`set_seed` seeds a numpy generator that draws one integer seed per reset,
    so the same seed gives the same sequence of initial states (and the same frames).
    """

    def __init__(self, backend: Backend, env_id: str = "", device=None):
        super().__init__(device=device, batch_size=torch.Size([]))
        self.backend = backend
        self.env_id = env_id
        self.physics_failures = 0
        self._rng = np.random.default_rng(0)
        self._last_obs = None
        self.observation_spec = Composite(
            observation=Unbounded((backend.obs_dim,), dtype=torch.float32, device=self.device)
        )
        self.action_spec = Bounded(
            low=torch.as_tensor(backend.action_low), high=torch.as_tensor(backend.action_high),
            shape=(len(backend.action_low),), dtype=torch.float32, device=self.device,
        )
        self.reward_spec = Unbounded((1,), dtype=torch.float32, device=self.device)
        flag = Categorical(2, shape=(1,), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone())

    def _set_seed(self, seed: int | None):
        self._rng = np.random.default_rng(seed)

    def _flags(self, terminated: bool, truncated: bool) -> dict:
        t = lambda b: torch.tensor([b], dtype=torch.bool, device=self.device)  # noqa: E731
        return {"done": t(terminated or truncated), "terminated": t(terminated), "truncated": t(truncated)}

    def _obs_tensor(self, obs: np.ndarray) -> torch.Tensor:
        self._last_obs = obs
        return torch.as_tensor(obs, dtype=torch.float32, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        obs = self.backend.reset(int(self._rng.integers(2**31 - 1)))
        return TensorDict({"observation": self._obs_tensor(obs), **self._flags(False, False)}, batch_size=[],
                          device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().cpu().numpy()
        try:
            obs, reward, terminated = self.backend.step(action)
            truncated = False
        except PhysicsInstability as err:
            self.physics_failures += 1
            log.warning("%s: physics instability, episode truncated (%s)", self.env_id, err)
            obs, reward, terminated, truncated = self._last_obs, 0.0, False, True
        return TensorDict(
            {
                "observation": self._obs_tensor(obs),
                "reward": torch.tensor([reward], dtype=torch.float32, device=self.device),
                **self._flags(terminated, truncated),
            },
            batch_size=[],
            # on the env's device: a device-less result would be moved with a whole-tensordict
            # ``.to`` when EnvBase.step nests it under "next", every step (docs/measurements.md)
            device=self.device,
        )
