"""The one interface every zoo model implements, so that training, evaluation and bench treat them alike."""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any, ClassVar

import torch

from trajkit.batch import Batch, Prediction


class TrajectoryModel(ABC):
    """A trajectory predictor over Batch objects.

    `predict(batch, robot_future)` accepts any planned path for the controlled agent, real or simulated,
    so the model can be asked how agents respond to a robot action. It must never read `batch.pos` after
    `batch.obs_len - 1` (tests check this for every registered model).
    """

    name: ClassVar[str]
    """Registry name, e.g. "red"."""
    display_name: ClassVar[str]
    """Name in tables, e.g. "RED"."""

    def __init__(self, config: dict[str, Any] | None = None):
        self.config: dict[str, Any] = dict(config or {})

    @abstractmethod
    def fit(self, train: Any, val: Any, config: Any) -> Any:
        """Fit on the training windows, early-stopping on validation; return the training history."""

    @abstractmethod
    def predict(self, batch: Batch, robot_future: torch.Tensor | None = None) -> Prediction:
        """Predict `batch.pred_len` future steps for every agent; `robot_future` [B, pred_len, 2] overrides the plan."""

    @abstractmethod
    def sample(
        self, batch: Batch, k: int, robot_future: torch.Tensor | None = None, seed: int = 0
    ) -> torch.Tensor:
        """Draw k future trajectories per agent: [k, B, N, pred_len, 2] metres."""

    @abstractmethod
    def save(self, directory: str | Path) -> Path:
        """Write weights, config and standardisation statistics to `directory`."""

    @classmethod
    @abstractmethod
    def load(cls, directory: str | Path) -> TrajectoryModel:
        """Read a model written by `save`, refusing one of another model or config."""
