"""Frame buffers: transitions stored in time order, 4-frame sequences gathered by index.

One class serves the four buffers of the paper (Appendix B.1): the static datasets
``B^SE``, ``B^SR``, ``B^TR`` (loaded from memmapped TensorDicts) and the learner's FIFO
``B^TL`` (50K transitions, the oldest replaced first).

Each row is one transition ``t``: ``pixels`` (frame ``o_t``), ``next_pixels`` (``o_{t+1}``),
``observation``, ``next_observation``, ``action``, ``reward`` (true reward, evaluation
only), ``terminated``, ``truncated``, ``done``, ``step_count`` (``t``) and
``episode_length`` (``H`` of the episode the row belongs to). Rows of an episode are
contiguous, so the sequence ending at row ``i`` is rows ``i-3 .. i`` clamped to the
episode start (``i - step_count[i]``) and, for a FIFO that wrapped, to the oldest row still
stored. Clamping repeats the first frame: the same padding as ``pixels_seq`` online.

Why not ``torchrl``'s ``SliceSampler``: index arithmetic is faster for batches of 4-frame
sequences (docs/measurements.md), and the static datasets need no sampler
state. ``next_pixels`` doubles the frame storage (not 4x as storing sequences would): it
keeps every transition's reward frame available even at episode ends.
"""
from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import unravel_key

from torchrl.data import ReplayBuffer
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.storages import Storage
from torchrl.data.replay_buffers.writers import Writer

from ..modules.networks import SEQ_LEN

__all__ = ["FrameBuffer", "TRANSITION_KEYS", "FrameStorage", "FrameWriter", "FrameSampler", "frame_replay_buffer",
           "relabel_frame_buffer", "STATE_ROWS"]

TRANSITION_KEYS = ("pixels", "next_pixels", "observation", "next_observation", "action", "reward",
                   "terminated", "truncated", "done", "step_count", "episode_length")
#: ``rows=`` value of a replay buffer whose batches are the state side of transitions with the
#: learned reward (:meth:`FrameBuffer.gather_states`): what SAC trains on
STATE_ROWS = "states"


class FrameBuffer:
    """A fixed-capacity, time-ordered transition store with sequence gathering.

    Args:
        capacity: maximum number of transitions; ``extend`` overwrites the oldest (FIFO).
        data: optional pre-filled TensorDict (e.g. a loaded memmapped dataset); its length
            sets ``capacity`` when ``capacity`` is None.
    """

    def __init__(self, capacity: int | None = None, data: TensorDictBase | None = None):
        if data is not None:
            missing = [k for k in TRANSITION_KEYS if k not in data.keys()]
            if missing:
                raise KeyError(f"FrameBuffer data lacks keys {missing}")
            capacity = capacity or data.shape[0]
            if data.shape[0] > capacity:
                raise ValueError(f"data has {data.shape[0]} rows, more than capacity {capacity}")
        if capacity is None or capacity <= 0:
            raise ValueError(f"capacity must be a positive int, got {capacity}")
        self.capacity = int(capacity)
        self._data = None
        self._size = 0
        self._cursor = 0  # next row to write
        self._learned_reward: torch.Tensor | None = None
        if data is not None:
            if data.shape[0] == self.capacity:
                self._data, self._size = data, self.capacity
            else:
                self.extend(data)

    # -- writing -----------------------------------------------------------------------------
    def extend(self, rows: TensorDictBase) -> torch.Tensor:
        """Append rows (time-ordered transitions) FIFO; returns the storage rows written."""
        rows = rows.select(*TRANSITION_KEYS)
        if self._data is None:
            self._data = _zeros_like_rows(rows, self.capacity)
        n = rows.shape[0]
        if n >= self.capacity:
            rows, n = rows[-self.capacity:], self.capacity
        idx = (torch.arange(n) + self._cursor) % self.capacity
        self._data[idx] = rows
        self._learned_reward = None
        self._cursor = int((self._cursor + n) % self.capacity)
        self._size = min(self.capacity, self._size + n)
        return idx

    def __len__(self) -> int:
        return self._size

    def clear(self) -> None:
        """Forget every stored row (capacity unchanged)."""
        self._data, self._size, self._cursor = None, 0, 0
        self._learned_reward = None

    def set_learned_rewards(self, rewards: torch.Tensor) -> None:
        """The learned reward ``[len(self), 1]`` of every stored row, in storage order (a
        relabelling's output): what :meth:`gather_states` returns as ``("next", "reward")``.
        Cleared by the next :meth:`extend`, so a batch never pairs new rows with old rewards."""
        if rewards.shape[0] != self._size:
            raise ValueError(f"{rewards.shape[0]} learned rewards for {self._size} stored rows")
        self._learned_reward = rewards.reshape(-1, 1)

    @property
    def data(self) -> TensorDictBase:
        """The stored rows in storage order (only the filled part)."""
        return self._data[: self._size] if self._size < self.capacity else self._data

    @property
    def oldest(self) -> int:
        return self._cursor if self._size == self.capacity else 0

    # -- reading -----------------------------------------------------------------------------
    def newest_rows(self, n: int | None = None) -> torch.Tensor:
        """Storage rows of the newest ``n`` rows (default: all), oldest first (a FIFO that
        wrapped starts at its cursor)."""
        size = self._size
        n = size if n is None else min(n, size)
        return (self.oldest + torch.arange(size - n, size)) % self.capacity

    def episode_start_rows(self) -> torch.Tensor:
        """Storage rows that begin an episode (``step_count`` 0: the reset observation)."""
        return torch.nonzero(self._data["step_count"].reshape(-1)[: self._size] == 0).flatten()

    def sample_indices(self, n: int, generator: torch.Generator | None = None, start_rows: int = 0) -> torch.Tensor:
        """``n`` uniform storage rows; with ``start_rows`` > 0 the last ``start_rows`` of them are
        drawn uniformly among :meth:`episode_start_rows` instead (0: the same draws as before the
        option existed)."""
        if self._size == 0:
            raise RuntimeError("cannot sample from an empty FrameBuffer")
        if not start_rows:
            return torch.randint(self._size, (n,), generator=generator)
        if not 0 < start_rows <= n:
            raise ValueError(f"start_rows={start_rows}: must lie in [0, {n}] (the batch's rows)")
        starts = self.episode_start_rows()
        if starts.numel() == 0:
            raise RuntimeError(f"no episode-start row (step_count 0) among the {self._size} stored rows "
                               f"to draw start_rows={start_rows} from")
        uniform = torch.randint(self._size, (n - start_rows,), generator=generator)
        return torch.cat([uniform, starts[torch.randint(starts.numel(), (start_rows,), generator=generator)]])

    def sequence_indices(self, idx: torch.Tensor, length: int = SEQ_LEN) -> torch.Tensor:
        """Row indices ``[N, length]`` of the frames ``t-length+1 .. t`` ending at rows ``idx``,
        clamped to the episode start and to the oldest stored row (padding by repetition)."""
        idx = torch.as_tensor(idx, dtype=torch.long)
        age = (idx - self.oldest) % self.capacity  # how many older rows are still stored
        back_limit = torch.minimum(self._data["step_count"][idx].reshape(-1).long(), age)
        offsets = torch.arange(length - 1, -1, -1)  # length-1, ..., 0
        back = torch.minimum(offsets.unsqueeze(0), back_limit.unsqueeze(1))
        return (idx.unsqueeze(1) - back) % self.capacity

    def gather(self, idx: torch.Tensor, keys=None) -> TensorDict:
        """Rows ``idx`` with ``pixels_seq`` (frames ending at ``o_t``) and the TorchRL-style
        ``("next", "pixels")`` / ``("next", "pixels_seq")`` (frames ending at ``o_{t+1}``)."""
        idx = torch.as_tensor(idx, dtype=torch.long)
        # without "pixels" or "next" entries the rows' own frames are not needed: skip their copy
        heads = [k if isinstance(k, str) else k[0] for k in map(unravel_key, keys or ())]
        frames = keys is None or any(h in ("pixels", "next") for h in heads)
        rows = (self._data if frames else self._data.exclude("pixels", "next_pixels"))[idx]
        seq_idx = self.sequence_indices(idx)
        pix = self._data["pixels"]
        seq = pix[seq_idx.reshape(-1)].reshape(*seq_idx.shape, *pix.shape[1:])
        out = TensorDict(
            {
                "pixels_seq": seq, "observation": rows["observation"],
                "action": rows["action"], "step_count": rows["step_count"],
                "episode_length": rows["episode_length"],
            },
            batch_size=[idx.shape[0]],
        )
        if frames:
            # at t = 0 the sequence is 4 copies of o_0; the next one is (o_0, o_0, o_0, o_1)
            next_seq = torch.cat([seq[:, 1:], rows["next_pixels"].unsqueeze(1)], 1)
            out["pixels"] = rows["pixels"]
            out["next"] = TensorDict({
                "pixels": rows["next_pixels"], "pixels_seq": next_seq,
                "observation": rows["next_observation"], "reward": rows["reward"],
                "terminated": rows["terminated"], "truncated": rows["truncated"], "done": rows["done"],
                "step_count": rows["step_count"] + 1, "episode_length": rows["episode_length"],
            }, batch_size=[idx.shape[0]])
        return out if keys is None else out.select(*keys)

    def gather_states(self, idx: torch.Tensor) -> TensorDict:
        """Rows ``idx`` as a SAC batch: ``observation``, ``action`` and ``("next", ...)``
        ``observation``, ``reward`` (the learned reward of :meth:`set_learned_rewards`, never the
        stored true reward), ``done``, ``terminated``; no frames are copied."""
        if self._learned_reward is None:
            raise RuntimeError("no learned rewards for the stored rows: relabel the buffer "
                               "(set_learned_rewards) after its last extend")
        idx = torch.as_tensor(idx, dtype=torch.long)
        data = self._data
        return TensorDict({
            "observation": data["observation"][idx], "action": data["action"][idx],
            "next": {"observation": data["next_observation"][idx],
                     "reward": self._learned_reward[idx.to(self._learned_reward.device)],
                     "done": data["done"][idx], "terminated": data["terminated"][idx]},
        }, batch_size=[idx.shape[0]])

    def next_sequence_index(self, length: int = SEQ_LEN) -> tuple[torch.Tensor, torch.Tensor]:
        """For bulk relabelling: indices of the frames of ``o_seq,t+1`` of every stored row.

        Returns ``(seq_index [N, length], extra_rows [E])``: ``seq_index`` points into the
        table ``cat(pixels[0..N), next_pixels[extra_rows])``, so each stored frame is encoded
        once. ``o_t+1`` is the next row's ``pixels`` when that row continues the episode, and
        the row's own ``next_pixels`` otherwise (episode ends, the newest row).
        """
        n = self._size
        rows = torch.arange(n)
        step = self._data["step_count"].reshape(-1)[:n].long() if n < self.capacity else \
            self._data["step_count"].reshape(-1).long()
        done = self._data["done"].reshape(-1)[:n] if n < self.capacity else self._data["done"].reshape(-1)
        newest = (self._cursor - 1) % self.capacity
        nxt = (rows + 1) % self.capacity
        follows = (rows != newest) & ~done & (step[nxt % n] == step + 1)
        extra_rows = rows[~follows]
        extra_pos = torch.full((n,), -1, dtype=torch.long)
        extra_pos[extra_rows] = n + torch.arange(extra_rows.numel())
        next_idx = torch.where(follows, nxt, extra_pos)
        seq = self.sequence_indices(rows, length)
        return torch.cat([seq[:, 1:], next_idx.unsqueeze(1)], 1), extra_rows

    # -- state -------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"data": None if self._data is None else self.data.to_dict(),
                "size": self._size, "cursor": self._cursor, "capacity": self.capacity}

    def load_state_dict(self, state: dict) -> None:
        self.capacity = int(state["capacity"])
        self._size, self._cursor = int(state["size"]), int(state["cursor"])
        self._data = None
        if state["data"] is not None:
            from .serialization import td_from_state

            stored = td_from_state(state["data"])
            self._data = stored if stored.shape[0] == self.capacity else \
                torch.cat([stored, _zeros_like_rows(stored, self.capacity - stored.shape[0])])


@torch.no_grad()
def relabel_frame_buffer(buf: FrameBuffer, reward, *, device=None, autocast=None) -> torch.Tensor:
    """Learned rewards ``[N, 1]`` of every row of ``buf`` (bulk relabelling; for DIFF-IL Eq. A.6).

    The stored frames (``o_t+1`` of a row is the next row's frame unless the episode ends
    there) and each row's sequence indices go to ``reward.relabel``
    (:meth:`~torchrl_diffil.transforms.SequenceReward.relabel`: a per-frame encoder encodes every
    frame once, :class:`~torchrl_diffil.transforms.StackedSequenceReward` each sequence): the same
    numbers as ``reward`` applied to every gathered row (tested), at a fraction of the cost.

    Args:
        buf: the frame buffer (e.g. ``B^TL``).
        reward: a :class:`~torchrl_diffil.transforms.SequenceReward` (e.g. the
            :class:`~torchrl_diffil.transforms.DIFFILReward`).
        device: where to encode (default: where the frames are).
        autocast: a context manager to encode under (e.g. bf16 autocast).
    """
    seq_idx, extra_rows = buf.next_sequence_index()
    data = buf.data
    frames = torch.cat([data["pixels"], data["next_pixels"][extra_rows]]).to(device)
    return reward.relabel(frames, seq_idx, current_index=torch.arange(len(buf), device=frames.device),
                          autocast=autocast)


def _zeros_like_rows(rows: TensorDictBase, n: int) -> TensorDict:
    """An in-memory TensorDict of ``n`` zero rows with the keys, shapes and dtypes of ``rows``."""
    return TensorDict({k: torch.zeros((n, *v.shape[1:]), dtype=v.dtype) for k, v in rows.items()}, [n])


def transitions_from_rollout(td: TensorDictBase) -> TensorDict:
    """Flatten a TorchRL rollout / collector batch (time last) into FrameBuffer rows.

    ``episode_length`` is the number of transitions of the row's episode when the episode
    ends inside ``td``; for an episode still running at the end of ``td`` it is left as the
    steps seen so far + 1 (collectors' in-flight episodes: only the learner buffer has them,
    and the learner's frames get no time label).
    """
    td = td.reshape(-1)
    step = td["step_count"].reshape(-1).long()
    done = td["next", "done"].reshape(-1)
    # episode id: increments after each done, and at each step_count == 0
    starts = (step == 0).long()
    ep = torch.cumsum(starts, 0)
    ep_len = torch.zeros_like(step)
    for e in ep.unique():
        m = ep == e
        ep_len[m] = int(step[m].max()) + 1
    return TensorDict(
        {
            "pixels": td["pixels"], "next_pixels": td["next", "pixels"],
            "observation": td["observation"], "next_observation": td["next", "observation"],
            "action": td["action"], "reward": td["next", "reward"],
            "terminated": td["next", "terminated"], "truncated": td["next", "truncated"],
            "done": done.reshape(-1, 1), "step_count": step.reshape(-1, 1),
            "episode_length": ep_len.reshape(-1, 1),
        },
        batch_size=[td.shape[0]],
    )


# ------------------------------------------------------------------------------------------
# The same buffer inside torchrl's ReplayBuffer
# ------------------------------------------------------------------------------------------
class _DumpsStateDict:
    """torchrl's ``dumps(path)`` / ``loads(path)`` through ``state_dict``: one ``torch.save`` file."""

    _dump_name: str

    def dumps(self, path) -> None:
        Path(path).mkdir(parents=True, exist_ok=True)
        torch.save(self.state_dict(), Path(path) / self._dump_name)

    def loads(self, path) -> None:
        self.load_state_dict(torch.load(Path(path) / self._dump_name, weights_only=True))


class FrameStorage(_DumpsStateDict, Storage):
    """A torchrl :class:`~torchrl.data.replay_buffers.Storage` over a :class:`FrameBuffer`.

    ``get(index)`` returns :meth:`FrameBuffer.gather`: the rows with their 4-frame
    ``pixels_seq`` and ``("next", "pixels_seq")``, gathered by index from frames stored once
    (only ``keys`` when given: e.g. the model losses' keys, which skips copying the rows' own
    frames). Writes go through :class:`FrameWriter` (FIFO, time order kept). Several storages
    may view one :class:`FrameBuffer`.
    """

    _dump_name = "frame_storage.pt"

    def __init__(self, buffer: FrameBuffer, keys=None):
        super().__init__(max_size=buffer.capacity)
        self.buffer = buffer
        self.keys = keys
        self._gather = buffer.gather_states if keys == STATE_ROWS else \
            (lambda index: buffer.gather(index, keys=keys))

    @property
    def max_size(self) -> int:
        return self.buffer.capacity

    @max_size.setter
    def max_size(self, value: int) -> None:  # set by Storage.__init__; the buffer's capacity rules
        pass

    def set(self, cursor, data, *, set_cursor: bool = True):
        raise RuntimeError("FrameStorage keeps transitions in time order: write through FrameWriter / ReplayBuffer.extend")

    def get(self, index) -> TensorDict:
        return self._gather(torch.as_tensor(index, dtype=torch.long).reshape(-1))

    def __len__(self) -> int:
        return len(self.buffer)

    def state_dict(self) -> dict:
        return self.buffer.state_dict()

    def load_state_dict(self, state_dict: dict) -> None:
        self.buffer.load_state_dict(state_dict)

    def _empty(self) -> None:
        self.buffer.clear()  # in place: other views of the same FrameBuffer stay in sync



class FrameWriter(Writer):
    """FIFO writer of time-ordered transitions into a :class:`FrameStorage` (oldest replaced first)."""

    def add(self, data: TensorDictBase) -> torch.Tensor:
        return self.extend(data.unsqueeze(0))

    def extend(self, data: TensorDictBase) -> torch.Tensor:
        return self._storage.buffer.extend(data)

    def _empty(self, empty_write_count: bool = True) -> None:
        pass

    def state_dict(self) -> dict:
        return {}  # the cursor lives in the storage's FrameBuffer

    def load_state_dict(self, state_dict: dict) -> None:
        pass

    def dumps(self, path) -> None:
        pass

    def loads(self, path) -> None:
        pass


class FrameSampler(_DumpsStateDict, Sampler):
    """Uniform row indices drawn from an explicit ``torch.Generator`` (reproducible, and its
    state is part of :meth:`state_dict`); the same draws as :meth:`FrameBuffer.sample_indices`,
    ``start_rows`` of each batch among the episodes' first rows."""

    _dump_name = "frame_sampler.pt"

    def __init__(self, generator: torch.Generator | None = None, start_rows: int = 0):
        super().__init__()
        self.generator = generator
        self.start_rows = start_rows

    def sample(self, storage: FrameStorage, batch_size: int) -> tuple[torch.Tensor, dict]:
        return storage.buffer.sample_indices(batch_size, self.generator, self.start_rows), {}

    def _empty(self) -> None:
        pass

    def state_dict(self) -> dict:
        return {} if self.generator is None else {"generator": self.generator.get_state()}

    def load_state_dict(self, state_dict: dict) -> None:
        if self.generator is not None and "generator" in state_dict:
            self.generator.set_state(state_dict["generator"])



def _collate_identity(batch):
    return batch  # FrameStorage.get already returns one batched TensorDict


def frame_replay_buffer(buffer: FrameBuffer, *, batch_size: int | None = None,
                        generator: torch.Generator | None = None, transform=None, keys=None,
                        start_rows: int = 0) -> ReplayBuffer:
    """A torchrl :class:`~torchrl.data.ReplayBuffer` over ``buffer``: :class:`FrameStorage`,
    :class:`FrameSampler`, :class:`FrameWriter`.

    ``rb.extend(rows)`` appends time-ordered transitions (:func:`transitions_from_rollout`
    rows); ``rb.sample()`` returns gathered rows with ``pixels_seq`` and ``("next",
    "pixels_seq")``, so a :class:`~torchrl_diffil.transforms.DIFFILReward` passed as
    ``transform`` labels each sampled batch with the current models. ``keys``: only those
    entries (no frame copies unless asked for), or :data:`STATE_ROWS`: SAC batches with the
    buffer's learned rewards (:meth:`FrameBuffer.gather_states`). ``start_rows``: that many
    rows of each batch drawn among the episodes' first rows (:meth:`FrameBuffer.sample_indices`).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_diffil.data import FrameBuffer, TRANSITION_KEYS, frame_replay_buffer
        >>> n = 10  # one episode of 10 transitions
        >>> shapes = {"pixels": (3, 32, 32), "next_pixels": (3, 32, 32), "observation": (3,),
        ...           "next_observation": (3,), "action": (1,)}
        >>> rows = TensorDict({k: torch.zeros(n, *shapes.get(k, (1,)),
        ...                    dtype=torch.uint8 if "pixels" in k else torch.float32) for k in TRANSITION_KEYS}, [n])
        >>> rows["step_count"] = torch.arange(n).reshape(n, 1)
        >>> rows["episode_length"] = torch.full((n, 1), n)
        >>> rb = frame_replay_buffer(FrameBuffer(capacity=100), batch_size=4, generator=torch.Generator().manual_seed(0))
        >>> rb.extend(rows).tolist()
        [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
        >>> batch = rb.sample()
        >>> batch["pixels_seq"].shape, batch["next", "pixels_seq"].shape
        (torch.Size([4, 4, 3, 32, 32]), torch.Size([4, 4, 3, 32, 32]))
    """
    return ReplayBuffer(storage=FrameStorage(buffer, keys), sampler=FrameSampler(generator, start_rows),
                        writer=FrameWriter(),
                        transform=transform, batch_size=batch_size, collate_fn=_collate_identity)
