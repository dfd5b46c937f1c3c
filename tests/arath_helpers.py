"""Helpers for the ARATH tests: small simulated bags and a bag rewriter for making bad inputs."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from trajkit.robot.bags import BagReader, BagWriter
from trajkit.sim.herd import HerdConfig, simulate_herd

SMALL = dict(n_cows=8, duration_s=5.0, seed=3, herd_radius_m=16.0,
             waypoints=[(-10.0, -3.0), (-2.0, 0.0), (6.0, 3.0), (10.0, -4.0)])
"""A few seconds, a few cows: the robot starts among them."""


def small_bag(folder: Path, fmt: str = "ros1", storage: str = "mcap", **kw: Any) -> Path:
    """Simulate a small bag into `folder` and return its path."""
    cfg = HerdConfig(**{**SMALL, **kw})
    path = folder / ("small.bag" if fmt == "ros1" else f"small_{storage}")
    simulate_herd(cfg, path, fmt=fmt, storage=storage)
    return path


Edit = Callable[[str, str, int, Any], Iterable[tuple[str, str, int, Any]]]


def rewrite_bag(src: Path, dst: Path, edit: Edit) -> Path:
    """Copy a ROS1 bag message by message through `edit(topic, msgtype, t, msg) -> messages to write`."""
    with BagReader(src) as r, BagWriter(dst, fmt="ros1") as w:
        types = dict(r.topics)
        for topic, t, msg in r.messages(list(types)):
            for topic2, msgtype2, t2, msg2 in edit(topic, types[topic], t, msg):
                w.write(topic2, msgtype2, t2, msg2)
    return dst
