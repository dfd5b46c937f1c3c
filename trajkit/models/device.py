"""The one device check: what `--device` (train, evaluate, bench) and the library's `device=` accept, and whether
this machine has it, so an unknown or absent device is one line naming the option before any work starts."""

from __future__ import annotations

import torch

from trajkit.core.errors import TrajkitError

DEVICES = "cpu, cuda or cuda:N"
"""The devices trajkit runs on, as the messages name them."""


def parse_device(device: str | torch.device) -> torch.device:
    """`device` as a torch.device if it names the CPU or a CUDA GPU (whether or not this machine has it); else the
    TrajkitError naming --device (an unknown name such as "gpu", or another backend)."""
    try:
        dev = device if isinstance(device, torch.device) else torch.device(str(device).strip())
    except (RuntimeError, ValueError):
        dev = None
    if dev is None or dev.type not in ("cpu", "cuda"):
        raise TrajkitError(f"--device {device!r} is not a device trajkit runs on ({DEVICES})")
    return dev


def check_device(device: str | torch.device) -> torch.device:
    """`device` as a torch.device if it is the CPU or a CUDA GPU this machine has (parse_device, then: cuda without
    a GPU, or with too high an index, is the TrajkitError naming --device)."""
    dev = parse_device(device)
    if dev.type == "cpu":
        return dev
    if not torch.cuda.is_available():
        raise TrajkitError(f"--device {device}: no CUDA device is available on this machine")
    if dev.index is not None and dev.index >= torch.cuda.device_count():
        raise TrajkitError(f"--device {device}: this machine has {torch.cuda.device_count()} CUDA device(s), "
                           f"cuda:0..cuda:{torch.cuda.device_count() - 1}")
    return dev
