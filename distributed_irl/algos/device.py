"""The torch devices of the learners' config keys (`sac.device`, `irl.device`) in this process; no ray.

`resolve_device` turns a key's value into a device this process can use, or refuses it in one line naming the key
(a ConfigError): CUDA asked where torch sees none is bad input, found before anything starts. Copies onto a GPU
go through pinned memory without blocking the host (`to_device`), as PyTorch's DataLoader with pin_memory does.
"""

from __future__ import annotations

import copy
import os
from typing import Any

import torch

from distributed_irl.config import ConfigError, ExperimentConfig


def _no_cuda_reason() -> str:
    if torch.version.cuda is None:
        return f"this torch ({torch.__version__}) is a CPU build: install a CUDA build beside the package (docs/gpu.md)"
    visible = os.environ.get("CUDA_VISIBLE_DEVICES")
    return "torch sees no GPU" + (f" (CUDA_VISIBLE_DEVICES={visible!r})" if visible is not None else "")


def resolve_device(name: str, key: str) -> torch.device:
    """The device `name` (auto, cpu, cuda, cuda:N; the config checked the form) means in this process.

    auto is cuda where torch sees a GPU, else cpu; cuda is the current GPU (cuda:0 unless set otherwise), with its
    index, so that tensors and generators compare equal on it.

    Raises:
        ConfigError: `key` asks for CUDA, or a GPU index, that this process does not have.
    """
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(name)
    if device.type != "cuda":
        return device
    if not torch.cuda.is_available():
        raise ConfigError(f"{key}: {name} asked for, but {_no_cuda_reason()}")
    count = torch.cuda.device_count()
    index = torch.cuda.current_device() if device.index is None else device.index
    if index >= count:
        raise ConfigError(f"{key}: {name} asked for, but torch sees {count} GPU{'s' if count != 1 else ''}")
    return torch.device("cuda", index)


def check_devices(cfg: ExperimentConfig) -> None:
    """Refuse (a ConfigError naming the key) a learner device this process cannot give: where the learners run
    here (serial mode; local mode's actors share this machine and its torch)."""
    resolve_device(cfg.sac.device, "sac.device")
    resolve_device(cfg.irl.device, "irl.device")


def to_device(tensor: torch.Tensor, device: torch.device) -> torch.Tensor:
    """`tensor` on `device`: itself where it is there already; onto a GPU from page-locked (pinned) memory, without
    blocking (the copy is ordered before any kernel that reads it on the current stream, and the pinned staging
    buffer is kept until it is done by torch's caching host allocator)."""
    if tensor.device == device:
        return tensor
    if device.type == "cuda" and tensor.device.type == "cpu":
        return tensor.pin_memory().to(device, non_blocking=True)
    return tensor.to(device)


def cpu_copy(tree: Any) -> Any:
    """A deep copy of a state (nested dicts, lists and tuples) with every tensor copied to the CPU: what a learner
    checkpoints or hands to the driver, whichever device it trains on."""
    if isinstance(tree, torch.Tensor):
        return tree.detach().to("cpu", copy=True)
    if isinstance(tree, dict):
        return {key: cpu_copy(value) for key, value in tree.items()}
    if isinstance(tree, (list, tuple)):
        return type(tree)(cpu_copy(value) for value in tree)
    return copy.deepcopy(tree)
