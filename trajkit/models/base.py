"""The one interface every zoo model implements, so that training, evaluation and bench treat them alike."""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, ClassVar

import torch

from trajkit.core.config import check_against_defaults
from trajkit.core.errors import TrajkitError
from trajkit.models.device import check_device
from trajkit.models.gaussian import samples
from trajkit.models.training import TrainConfig, load_tensors, train_model
from trajkit.table.batch import Batch, Prediction, require_finite, slice_batch, window_chunks
from trajkit.table.schema import GRID_HZ

LOSS_STEPS = ("future", "all")
"""A teacher-forced model's loss span (`[model] loss_steps`): "future", the paper's (Eq. 9-10: t_obs+1 .. t_pred),
or "all" (every step of the window, observed ones included)."""
OUTPUTS = ("position", "displacement")
"""What a Gaussian head predicts (`[model] output` of RED and SLSTM): the position itself (the paper, section 4.2)
or the step from the previous position (positions are then the cumulative sum)."""


def check_choice(model: str, config: dict[str, Any], key: str, choices: tuple[str, ...]) -> str:
    """config[key], refused with a clear error unless it is one of `choices`."""
    value = config[key]
    if value not in choices:
        raise TrajkitError(f"model {model!r}: [model] {key} must be one of {', '.join(choices)}, got {value!r}")
    return str(value)


def check_loss_steps(model: str, config: dict[str, Any]) -> str:
    """The model's loss span (LOSS_STEPS), checked."""
    return check_choice(model, config, "loss_steps", LOSS_STEPS)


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
    default_config: ClassVar[dict[str, Any]] = {}
    """Hyper-parameters and their defaults; a config's keys are typed like these (trajkit.core.config)."""
    config_types: ClassVar[dict[str, Any]] = {}
    """Types of config keys whose default cannot show it (an empty list), e.g. {"types": list[str]}."""
    fixed_config: ClassVar[dict[str, tuple[Any, str, str]]] = {}
    """A variant's defining settings: key -> (value, what the variant is, the model to use instead); a config that
    changes one is refused, so a variant's name always means its form."""
    legacy_config: ClassVar[dict[str, Any]] = {}
    """Config keys added after models were saved, with the value that gives a model saved without them the form it
    was trained with (issue 12 made the paper's forms the defaults: e.g. RED saved before has output
    "displacement"), so an old model folder loads as what it is, not as today's default."""
    reads_robot_plan: ClassVar[bool] = False
    """Whether predictions depend on the controlled agent's planned future (`robot_future`); tests hold every
    model to its word (ResponseRNN does, the baselines do not)."""
    generative: ClassVar[bool]
    """Whether the model is a sampler (docs/metrics.md): True for one whose prediction is a distribution that
    evaluation draws roll-outs from (Social-LSTM and ResponseRNN sample their Gaussians, as in the paper), so its
    ADE/FDE are the mean over k draws; False for a deterministic model (CTRV, RED: the paper's are one forecast
    each), scored on its one prediction under every protocol, whose `sample` returns k identical copies of
    `predict`'s means (`point_samples`). Every registered model declares it (the registry refuses one that does
    not)."""
    unfitted: ClassVar[str | None] = None
    """Set by a model that predicts without training (`--model ctrv`, trajkit.models.pretrained): what the one built
    by name from its zoo config, without a fit, lacks (said where it is scored); None: it needs trained weights."""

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

    @property
    def precision(self) -> str:
        """The inference precision (`set_precision`); float32 unless a model offers another."""
        return "float32"

    def unseen_types_note(self, types: Iterable[str]) -> str:
        """What a model with networks per agent type does with `types` it never trained on (said where it is scored,
        as `evaluate` does); "" for a model that treats every type alike."""
        return ""

    def set_precision(self, precision: str) -> None:
        """Inference precision: every model predicts in float32; ResponseRNN also offers "bfloat16" (planning)."""
        if precision != "float32":
            raise TrajkitError(f"model {getattr(self, 'name', type(self).__name__)!r} predicts in float32 only "
                               f"(bfloat16 inference is ResponseRNN's), not {precision!r}")

    @abstractmethod
    def save(self, directory: str | Path) -> Path:
        """Write weights, config and standardisation statistics to `directory`."""

    @classmethod
    @abstractmethod
    def load(cls, directory: str | Path) -> TrajectoryModel:
        """Read a model written by `save`, refusing one of another model or config."""


MODEL_FILE = "model.json"
WEIGHTS_FILE = "weights.pt"


def write_model_meta(directory: str | Path, meta: dict[str, Any]) -> Path:
    """Write a model's identity (name, config, horizon, statistics) as `model.json` in `directory`, atomically."""
    from trajkit.core.io import ensure_writable_dir, write_text_atomic

    d = ensure_writable_dir(directory)
    return write_text_atomic(d / MODEL_FILE, json.dumps(meta, indent=2, sort_keys=True) + "\n")


def read_model_meta(directory: str | Path, expect_name: str | None = None) -> dict[str, Any]:
    """Read `model.json` from `directory`; refuse a missing/corrupt one or one of a model other than `expect_name`."""
    path = Path(directory) / MODEL_FILE
    if not path.is_file():
        raise TrajkitError(f"{directory}: no {MODEL_FILE}: not a trained trajkit model folder")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise TrajkitError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(meta, dict) or "name" not in meta:
        raise TrajkitError(f"{path}: has no model name")
    if expect_name is not None and meta["name"] != expect_name:
        raise TrajkitError(f"{path}: holds a {meta['name']!r} model, not {expect_name!r}")
    return meta


def check_config(name: str, defaults: dict[str, Any], config: dict[str, Any] | None,
                 source: str | None = None, section: str | None = None,
                 types: dict[str, Any] | None = None) -> dict[str, Any]:
    """Defaults updated by `config`, each key typed like its default; a problem is an error naming `source`
    (default: the model) and `section`."""
    return check_against_defaults(name, defaults, config, source or f"model {name!r} config", section, types)


def horizon_of(train: Any) -> dict[str, Any]:
    """The horizon a model is trained for: obs_len and pred_len in grid steps and the grid rate hz of the windows."""
    return {"obs_len": int(train.spec.obs_len), "pred_len": int(train.spec.pred_len), "hz": float(train.hz)}


def read_horizon(raw: dict[str, Any]) -> dict[str, Any]:
    """A saved horizon with its types (models saved before the rate was recorded were trained at 15 Hz)."""
    out: dict[str, Any] = {k: int(v) for k, v in raw.items() if k != "hz"}
    if out:
        out["hz"] = float(raw.get("hz", GRID_HZ))
    return out


def check_rate(model: TrajectoryModel, hz: float, source: str = "windows") -> None:
    """Refuse to run a model trained on one grid rate on windows of another (its steps would mean other times)."""
    trained = (getattr(model, "horizon", None) or {}).get("hz")
    if trained is not None and abs(float(trained) - float(hz)) > 1e-9:
        raise TrajkitError(f"{source}: model {model.name!r} was trained on a {float(trained):g} Hz grid; these windows "
                           f"are at {float(hz):g} Hz")


def point_samples(pred: Prediction, k: int) -> torch.Tensor:
    """The `sample` of a deterministic model (`generative = False`): k identical copies [k, B, N, P, 2] of its one
    prediction, the means of `pred`."""
    mean = pred.params[..., :2]
    return mean.unsqueeze(0).expand(k, *mean.shape).clone()


def chunked_samples(batch: Batch, k: int, budget: int, roll: Callable[[Batch], torch.Tensor]) -> torch.Tensor:
    """k sampled roll-outs per window, [k, B, N, P, 2], in passes of windows whose graphs hold at most about
    `budget / k` edges (bounded memory); `roll(sub)` returns the k roll-outs of the windows `sub` as [k * b, ...]."""
    parts = []
    for sl in window_chunks(batch, max(budget // max(k, 1), 1)):
        sub = slice_batch(batch, sl)
        parts.append(roll(sub).view(k, sub.size, *batch.pos.shape[1:2], batch.pred_len, 2))
    return torch.cat(parts, dim=1)


class TorchTrajectoryModel(TrajectoryModel):
    """A TrajectoryModel whose parameters live in one torch nn.Module; fit/sample/save/load are generic here.

    A subclass sets `name`/`display_name` (via zoo.register), `default_config`, and implements `build()` (the
    nn.Module from `self.config`), `loss(batch)` (a scalar training loss, may use the future of targets) and
    `predict(batch, robot_future)`. It may override `prepare(train)` to fit statistics from the training windows
    (keep them in `self.extra`, JSON-able, so they are saved) and `sample` (default: draws from predict's
    Gaussians). Standardisation statistics of the table (`self.stats`, metres) are set by `fit` and saved.
    """

    default_config: ClassVar[dict[str, Any]] = {}
    generative: ClassVar[bool] = True
    """The default `sample` draws from `predict`'s Gaussians: a sampler, unless a subclass says otherwise."""

    def __init__(self, config: dict[str, Any] | None = None):
        super().__init__(check_config(getattr(self, "name", type(self).__name__), self.default_config, config,
                                      types=self.config_types))
        self.stats: dict[str, list[float]] = {"mean": [0.0, 0.0], "std": [1.0, 1.0]}
        self.horizon: dict[str, Any] = {}
        for key, (value, what, other) in self.fixed_config.items():
            if self.config[key] != value:
                shown = str(value).lower() if isinstance(value, bool) else f'"{value}"'
                raise TrajkitError(f"model {self.name!r} is {what}: {key} must stay {shown} (use {other})")
        self.extra: dict[str, Any] = {}
        self.data_hash: str = ""
        self.history: list[dict[str, Any]] = []
        self.device = torch.device("cpu")
        self.net: torch.nn.Module = self.build()

    # --- what a subclass provides ---
    @abstractmethod
    def build(self) -> torch.nn.Module:
        """The network, built from `self.config`."""

    @abstractmethod
    def loss_terms(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """The training loss on `batch` (on self.device) as (sum of its terms, number of terms): the loss is their
        ratio, and a batch split into passes adds the sums and counts, so its loss is that of the whole batch."""

    def loss(self, batch: Batch) -> torch.Tensor:
        """Scalar training loss on `batch`: the mean of its terms; lower is better; also used for validation."""
        total, count = self.loss_terms(batch)
        return total / count.clamp(min=1)

    def prepare(self, train: Any) -> None:
        """Fit model-specific statistics on the training windows before training (default: none)."""

    # --- generic machinery ---
    @property
    def mean_t(self) -> torch.Tensor:
        """Standardisation mean [2] as a float32 tensor on the model's device."""
        return torch.tensor(self.stats["mean"], dtype=torch.float32, device=self.device)

    @property
    def std_t(self) -> torch.Tensor:
        """Standardisation std [2] as a float32 tensor on the model's device."""
        return torch.tensor(self.stats["std"], dtype=torch.float32, device=self.device)

    def prepared(self, batch: Batch, robot_future: torch.Tensor | None = None) -> Batch:
        """The batch a prediction reads: inputs checked finite (`require_finite`), on the model's device, with the
        planned `robot_future` applied; the network put in evaluation mode."""
        batch = require_finite(batch, robot_future)
        self.eval_mode()
        return batch.to(self.device).with_robot_future(robot_future)

    def eval_mode(self) -> None:
        """Put the network in evaluation mode (nothing to do, and no module walk, when it already is)."""
        if self.net.training:
            self.net.eval()

    def to(self, device: str | torch.device) -> TorchTrajectoryModel:
        """Move the network to `device` ("cpu", "cuda"); refuse an unknown or absent one (device.check_device)."""
        device = check_device(device)
        self.device = device
        self.net.to(device)
        return self

    def set_data(self, train: Any) -> None:
        """Take the standardisation statistics, horizon and data hash from a WindowSet."""
        self.stats = train.stats
        self.horizon = horizon_of(train)
        self.data_hash = train.data_hash

    def fit(self, train: Any, val: Any, config: Any = None) -> list[dict[str, Any]]:
        """Train on `train` (a WindowSet), early-stopping on `val`, with trajkit.models.training; return the history."""
        cfg = config if isinstance(config, TrainConfig) else TrainConfig.from_dict(config)
        self.set_data(train)
        torch.manual_seed(cfg.seed)
        self.net = self.build()
        self.to(cfg.device)
        self.prepare(train)
        self.history = train_model(self, train, val, cfg)
        return self.history

    def sample(
        self, batch: Batch, k: int, robot_future: torch.Tensor | None = None, seed: int = 0
    ) -> torch.Tensor:
        """k draws per agent from the per-step Gaussians of `predict` (independent across steps)."""
        pred = self.predict(batch, robot_future)
        g = torch.Generator().manual_seed(seed)
        return samples(pred.params.cpu(), k, g).to(pred.params.device)

    def identity(self) -> dict[str, Any]:
        """What makes a trained model what it is: name, config, horizon (compared on load and resume)."""
        return {"name": self.name, "config": self.config, "horizon": self.horizon}

    def save(self, directory: str | Path) -> Path:
        """Write weights (weights.pt) and model.json (name, config, horizon, stats, extra, data hash, history)."""
        from trajkit.core.io import atomic_path, ensure_writable_dir

        d = ensure_writable_dir(directory)
        with atomic_path(d / WEIGHTS_FILE) as tmp:
            torch.save({k: v.detach().cpu() for k, v in self.net.state_dict().items()}, tmp)
        write_model_meta(d, {**self.identity(), "stats": self.stats, "extra": self.extra,
                             "data_hash": self.data_hash, "history": self.history})
        return d

    @classmethod
    def load(cls, directory: str | Path) -> TorchTrajectoryModel:
        """Read a model written by `save`; refuse one of another model, or weights that do not fit the config."""
        meta = read_model_meta(directory, expect_name=cls.name)
        saved = dict(meta.get("config") or {})
        # a key the saved config lacks was added later: the model then had the form that key's legacy value names
        model = cls({**{k: v for k, v in cls.legacy_config.items() if k not in saved}, **saved})
        model.horizon = read_horizon(meta.get("horizon", {}))
        model.stats = meta["stats"]
        model.extra = meta.get("extra", {})
        model.data_hash = meta.get("data_hash", "")
        model.history = meta.get("history", [])
        path = Path(directory) / WEIGHTS_FILE
        if not path.is_file():
            raise TrajkitError(f"{directory}: no {WEIGHTS_FILE}")
        state = load_tensors(path)
        model.load_state(state, str(path))
        return model

    def load_state(self, state: dict[str, torch.Tensor], source: str) -> None:
        """Load network weights; a checkpoint of another config is an error naming `source`."""
        try:
            self.net.load_state_dict(state)
        except RuntimeError as e:
            first = str(e).strip().splitlines()[0]
            raise TrajkitError(f"{source}: weights do not fit model {self.name!r} with config {self.config} "
                               f"({first})") from None
