"""Replay ring buffer of transitions that also knows whole episodes (numpy, explicit rng).

Transitions arrive in chunks, possibly interleaving several environments' episodes; each keeps
its episode id and step index t. `sample` draws uniform transition batches for SAC and
`sample_episodes` draws whole completed episodes for the reward learner. When the ring wraps,
every episode that loses a transition stops being sampleable as a whole episode. The buffer
stores the env's raw rewards; learned rewards are relabelled at sample time by the learner.
No ray; the Arrow snapshot is plain pyarrow.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pyarrow as pa

from distributed_irl.types import EpisodeBatch, TransitionBatch

_FIELDS = TransitionBatch._fields


class EpisodeReplay:
    """A ring of `capacity` transitions with an index of its completed episodes."""

    def __init__(self, capacity: int, obs_dim: int, action_dim: int) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.obs_dim = obs_dim
        self.action_dim = action_dim
        self._data = {
            "obs": np.zeros((capacity, obs_dim), np.float32),
            "action": np.zeros((capacity, action_dim), np.float32),
            "reward": np.zeros(capacity, np.float32),
            "next_obs": np.zeros((capacity, obs_dim), np.float32),
            "terminated": np.zeros(capacity, bool),
            "truncated": np.zeros(capacity, bool),
            "step": np.zeros(capacity, np.int64),
            "episode_id": np.full(capacity, -1, np.int64),
            "policy_version": np.zeros(capacity, np.int64),
            "behaviour_log_prob": np.zeros(capacity, np.float32),
            "collided": np.zeros(capacity, bool),
        }
        self._cursor = 0
        self.num_added = 0
        """Transitions added since creation (including overwritten ones)."""
        self._open: dict[int, list[np.ndarray]] = {}
        self._complete: dict[int, np.ndarray] = {}
        self._complete_ids: list[int] = []

    def __len__(self) -> int:
        return min(self.num_added, self.capacity)

    @property
    def num_complete_episodes(self) -> int:
        return len(self._complete_ids)

    def add(self, batch: TransitionBatch) -> None:
        """Append transitions in the order they happened (episodes may interleave)."""
        count = len(batch.reward)
        if count == 0:
            return
        if count > self.capacity:
            raise ValueError(f"a chunk of {count} transitions does not fit a replay of capacity {self.capacity}")
        slots = (self._cursor + np.arange(count)) % self.capacity
        self._forget(np.unique(self._data["episode_id"][slots]))
        for name in _FIELDS:
            self._data[name][slots] = np.asarray(getattr(batch, name))
        self._cursor = int((self._cursor + count) % self.capacity)
        self.num_added += count
        self._index(slots)

    def _index(self, slots: np.ndarray) -> None:
        """Record freshly written slots (in time order) in the episode index.

        An episode is tracked from its step 0 on; one whose start is gone (overwritten, or written
        before a snapshot began) is never offered as a whole episode.
        """
        ids = self._data["episode_id"][slots]
        ends = self._data["terminated"][slots] | self._data["truncated"][slots]
        steps = self._data["step"][slots]
        finished = []
        for episode_id in np.unique(ids).tolist():
            mine = np.flatnonzero(ids == episode_id)
            if episode_id not in self._open:
                if steps[mine[0]] != 0 or episode_id in self._complete:  # no start, or an id already taken
                    continue
                self._open[episode_id] = []
            self._open[episode_id].append(slots[mine])
            if ends[mine[-1]]:
                finished.append((mine[-1], episode_id))
        for _, episode_id in sorted(finished):  # in the order the episodes ended
            self._complete[episode_id] = np.concatenate(self._open.pop(episode_id))
            self._complete_ids.append(episode_id)

    def _forget(self, episode_ids: np.ndarray) -> None:
        """Drop episodes about to lose a transition to the ring."""
        for episode_id in episode_ids.tolist():
            if episode_id < 0:
                continue
            self._open.pop(episode_id, None)
            if self._complete.pop(episode_id, None) is not None:
                self._complete_ids.remove(episode_id)

    def sample(self, batch_size: int, rng: np.random.Generator) -> TransitionBatch:
        """`batch_size` transitions drawn uniformly with replacement."""
        if len(self) == 0:
            raise ValueError("cannot sample from an empty replay")
        index = rng.integers(len(self), size=batch_size)
        return TransitionBatch(**{name: self._data[name][index] for name in _FIELDS})

    def sample_episodes(self, num_episodes: int, rng: np.random.Generator) -> EpisodeBatch:
        """`num_episodes` completed episodes drawn uniformly with replacement, flattened."""
        if not self._complete_ids:
            raise ValueError("no completed episode in the replay yet")
        picks = rng.integers(len(self._complete_ids), size=num_episodes)
        slots = [self._complete[self._complete_ids[p]] for p in picks]
        flat = np.concatenate(slots)
        last = [s[-1] for s in slots]
        return EpisodeBatch(
            obs=self._data["obs"][flat],
            action=self._data["action"][flat],
            step=self._data["step"][flat],
            episode=np.repeat(np.arange(num_episodes), [len(s) for s in slots]),
            num_episodes=num_episodes,
            behaviour_log_prob=self._data["behaviour_log_prob"][flat],
            terminated=self._data["terminated"][last],
            collided=self._data["collided"][last],
        )

    # ----------------------------------------------------------------------- snapshot

    def to_arrow(self) -> pa.Table:
        """The ring's slots as an Arrow table, with the cursor and counters in its metadata."""
        columns = {}
        for name in _FIELDS:
            values = self._data[name][: len(self)]
            if values.ndim == 2:
                columns[name] = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])
            else:
                columns[name] = pa.array(values)
        metadata = {
            b"capacity": str(self.capacity).encode(),
            b"num_added": str(self.num_added).encode(),
            b"cursor": str(self._cursor).encode(),
        }
        return pa.table(columns).replace_schema_metadata(metadata)

    @classmethod
    def from_arrow(cls, table: pa.Table) -> EpisodeReplay:
        """Rebuild a replay exactly (slots, cursor, counters, episode index) from `to_arrow` output."""
        meta = table.schema.metadata
        replay = cls(
            int(meta[b"capacity"]),
            table.schema.field("obs").type.list_size,
            table.schema.field("action").type.list_size,
        )
        size = len(table)
        for name in _FIELDS:
            if name not in table.column_names:  # a snapshot older than the field: its zeros stand
                continue
            column = table.column(name).combine_chunks()
            if isinstance(column.type, pa.FixedSizeListType):
                replay._data[name][:size] = column.flatten().to_numpy().reshape(size, column.type.list_size)
            else:
                replay._data[name][:size] = column.to_numpy(zero_copy_only=False)
        replay.num_added = int(meta[b"num_added"])
        replay._cursor = int(meta[b"cursor"])
        start = replay._cursor if replay.num_added >= replay.capacity else 0
        replay._index((start + np.arange(size)) % replay.capacity)
        return replay


def save_replay(replay: EpisodeReplay, path: str | Path) -> None:
    """Write an Arrow IPC snapshot atomically (temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = replay.to_arrow()
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        with pa.OSFile(tmp, "wb") as sink, pa.ipc.new_file(sink, table.schema) as writer:
            writer.write_table(table)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def check_replay_file(path: str | Path) -> None:
    """Refuse a snapshot that is not a whole Arrow file (cut short by a full disk, say), naming it."""
    try:
        with pa.memory_map(str(path), "r") as source:
            pa.ipc.open_file(source)  # reads the footer: a file cut short has none
    except (OSError, pa.ArrowInvalid) as exc:
        raise ValueError(f"{path}: not a readable replay snapshot ({str(exc).splitlines()[0][:120]})") from None


def load_replay(path: str | Path) -> EpisodeReplay:
    """Read a snapshot written by `save_replay`."""
    with pa.memory_map(str(path), "r") as source:
        return EpisodeReplay.from_arrow(pa.ipc.open_file(source).read_all())
