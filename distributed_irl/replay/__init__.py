"""The replay: a ring of transitions that knows whole episodes (`ring`), and the buffer the runtimes share
(`buffer`: the ring behind per-consumer rate limits, with snapshots). No ray."""

from distributed_irl.replay.buffer import InsertReceipt, RateLimiter, ReplayBuffer
from distributed_irl.replay.ring import EpisodeReplay, check_replay_file, load_replay, save_replay

__all__ = [
    "EpisodeReplay",
    "InsertReceipt",
    "RateLimiter",
    "ReplayBuffer",
    "check_replay_file",
    "load_replay",
    "save_replay",
]
