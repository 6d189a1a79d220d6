"""A tiny TorchRL env with random uint8 frames, for transform and pipeline tests.

Each step draws a new frame ``pixels`` ``[3, S, S]`` and keeps ``pixels_seq`` ``[L, 3, S, S]``,
the last ``L`` frames ending at ``pixels`` and padded at the episode start by repeating the
first frame (the project's ``pixels_seq`` convention). Episodes are truncated after
``max_steps`` steps. The reward is zero: a learned-reward transform replaces it.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase


class SyntheticPixelEnv(EnvBase):
    def __init__(
        self,
        image_size: int = 32,
        seq_len: int = 4,
        max_steps: int = 8,
        low: int = 0,
        high: int = 256,
        seed: int = 0,
    ) -> None:
        super().__init__(device="cpu", batch_size=[])
        self.image_size, self.seq_len, self.max_steps = image_size, seq_len, max_steps
        self.low, self.high = low, high
        frame_shape = (3, image_size, image_size)
        self.observation_spec = Composite(
            observation=Unbounded((4,)),
            pixels=Bounded(0, 255, frame_shape, dtype=torch.uint8),
            pixels_seq=Bounded(0, 255, (seq_len, *frame_shape), dtype=torch.uint8),
        )
        self.action_spec = Bounded(-1.0, 1.0, (1,))
        self.reward_spec = Unbounded((1,))
        self.full_done_spec = Composite(
            done=Categorical(2, (1,), dtype=torch.bool),
            terminated=Categorical(2, (1,), dtype=torch.bool),
            truncated=Categorical(2, (1,), dtype=torch.bool),
        )
        self._set_seed(seed)

    def _set_seed(self, seed: int | None) -> None:
        self._gen = torch.Generator().manual_seed(0 if seed is None else seed)

    def _frame(self) -> torch.Tensor:
        shape = (3, self.image_size, self.image_size)
        return torch.randint(self.low, self.high, shape, generator=self._gen, dtype=torch.uint8)

    def _output(self, frame: torch.Tensor) -> TensorDict:
        truncated = torch.tensor([self._t >= self.max_steps])
        return TensorDict(
            observation=torch.randn(4, generator=self._gen),
            pixels=frame,
            pixels_seq=self._seq.clone(),
            done=truncated.clone(),
            terminated=torch.zeros(1, dtype=torch.bool),
            truncated=truncated,
            batch_size=[],
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDict:
        frame = self._frame()
        self._t = 0
        self._seq = frame.expand(self.seq_len, *frame.shape).clone()
        return self._output(frame)

    def _step(self, tensordict: TensorDictBase) -> TensorDict:
        frame = self._frame()
        self._t += 1
        self._seq = torch.cat([self._seq[1:], frame[None]])
        out = self._output(frame)
        out["reward"] = torch.zeros(1)
        return out
