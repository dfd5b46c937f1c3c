"""The legal ranges of the numeric settings, defined once: the command line's option types (trajkit.cli.base.ranged)
and the library functions behind them check the same rule and raise the same one-line TrajkitError, so a user of
the CLI and a Python caller read the same message ("--epochs must be at least 1, got 0")."""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import Any

from trajkit.core.errors import TrajkitError


@dataclass(frozen=True)
class Range:
    """A numeric option's legal values: whole numbers (`integer`) or finite floats, at least `lo` (more than `lo`
    when `lo_open`), at most `hi`; `unit` and `why` go into the message."""

    option: str
    integer: bool = True
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    unit: str = ""
    why: str = ""

    def rule(self) -> str:
        """The rule in words, as the messages put it: "at least 1", "in 1..500", "> 0 s", "a finite number"."""
        unit = f" {self.unit}" if self.unit else ""
        if self.lo is not None and self.hi is not None:
            text = f"in ({_num(self.lo)}, {_num(self.hi)}]" if self.lo_open else f"in {_num(self.lo)}..{_num(self.hi)}"
        elif self.lo is not None:
            text = (f"> {_num(self.lo)}" if self.lo_open
                    else f"at least {_num(self.lo)}" if self.integer and self.lo != 0 else f">= {_num(self.lo)}")
        elif self.hi is not None:
            text = f"at most {_num(self.hi)}"
        else:
            text = "a whole number" if self.integer else "a finite number"
        return text + unit + (f" ({self.why})" if self.why else "")

    def fails(self, value: float) -> bool:
        """Whether `value` (a number) is outside the range."""
        if self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo):
            return True
        return self.hi is not None and value > self.hi


def _num(x: float) -> str:
    """A number as the messages print it: 1, 2000000, 0.5, 1e-06."""
    return str(x) if isinstance(x, int) else f"{x:g}"


_WINDOWS = "windows, a seeded draw"
RANGES: dict[str, Range] = {
    # training (TrainConfig) and its window caps
    "epochs": Range("--epochs", lo=1, why="passes over the training windows"),
    "batch_size": Range("--batch-size", lo=1, why="windows per optimiser step"),
    "patience": Range("--patience", lo=0, why="0: no early stopping"),
    "max_train_windows": Range("--max-train-windows", lo=1, why=_WINDOWS),
    "max_val_windows": Range("--max-val-windows", lo=1, why=_WINDOWS),
    "max_test_windows": Range("--max-test-windows", lo=1, why=_WINDOWS),
    "max_windows": Range("--max-windows", lo=1, why=_WINDOWS),
    "max_rollout_windows": Range("--max-rollout-windows", lo=0),
    "rollout_samples": Range("--rollout-samples", lo=0),
    "workers": Range("--workers", lo=1, why="processes in parallel"),
    "buffer_rows": Range("--buffer-rows", lo=1, why="rows of scenes held at once"),
    "max_runs": Range("--max-runs", lo=1),
    "seed": Range("--seed", lo=0, why="numpy seeds are >= 0"),
    # windows and scoring
    "obs": Range("--obs", lo=2, why="observed grid steps: a velocity needs two"),
    "pred": Range("--pred", lo=1, why="predicted grid steps"),
    "k": Range("--k", lo=0, why="samples per window; 0: no sampling"),
    "robot_radius": Range("--robot-radius", integer=False, lo=0, lo_open=True, unit="m"),
    # respond and plan
    "at": Range("--at", integer=False, unit="s"),
    "turn_deg": Range("--turn-deg", integer=False, lo=0, hi=180, lo_open=True, unit="degrees"),
    "turn_rates": Range("--turn-rates", lo=1),
    "speeds": Range("--speeds", lo=1),
    "max_turn_deg": Range("--max-turn-deg", integer=False, lo=0, unit="deg/s"),
    "max_speed": Range("--max-speed", integer=False, lo=0, lo_open=True, unit="m/s"),
    "safety_m": Range("--safety-m", integer=False, lo=0, lo_open=True, unit="m"),
    # the simulators
    "cows": Range("--cows", lo=1, hi=500),
    "duration": Range("--duration", integer=False, lo=0.5, lo_open=True, unit="s"),
    "response_strength": Range("--response-strength", integer=False, lo=0, hi=10,
                               why="0 = the herd ignores the robot"),
    "planted_duration": Range("--duration", integer=False, lo=1, lo_open=True, unit="s"),
    "seeds": Range("--seeds", lo=1, why="worlds"),
    "first_seed": Range("--first-seed", lo=0, hi=9999),
    "n_paths": Range("--paths", lo=3, why="the reference and two to rank"),
    "n_starts": Range("--starts", lo=1),
    # plan-loop
    "episodes": Range("--episodes", lo=1),
    "loop_cows": Range("--cows", lo=2, hi=500),
    "max_s": Range("--max-s", integer=False, lo=0, lo_open=True, unit="s"),
    "replan_s": Range("--replan-s", integer=False, lo=0, lo_open=True, unit="s"),
    "safety_weight": Range("--safety-weight", integer=False, lo=0),
    "crowding_weight": Range("--crowding-weight", integer=False, lo=0),
    "lookahead_s": Range("--lookahead-s", integer=False, lo=0, unit="s"),
    "via_headings": Range("--via-headings", lo=0, why="0: the arcs only"),
    "via_m": Range("--via-m", integer=False, lo=0, lo_open=True, unit="m"),
    # tracks
    "match_m": Range("--match", integer=False, lo=0, lo_open=True, unit="m"),
    "min_returns": Range("--min-returns", lo=0, why="0: all cows count"),
}
"""Every ranged setting by name (the name a library function checks; the option the message names)."""


def check_range(name: str, value: Any) -> Any:
    """`value` of the setting `name` (RANGES), a number or the text of one (converted), if legal; else the one-line
    TrajkitError naming the option. None (an option left unset) passes."""
    r = RANGES[name]
    if value is None:
        return None
    number = _number(r, value)
    if r.fails(number):
        raise TrajkitError(f"{r.option} must be {r.rule()}, got {_num(number)}")
    return number


def _number(r: Range, value: Any) -> float:
    """`value` as the range's kind of number (an int, or a finite float), else the error naming the option."""
    number: float | None = None
    if isinstance(value, bool):
        pass
    elif r.integer:
        try:
            number = int(value.strip()) if isinstance(value, str) else operator.index(value)
        except (TypeError, ValueError):
            if isinstance(value, float) and value.is_integer():
                number = int(value)
    else:
        try:
            number = float(value)
        except (TypeError, ValueError):
            pass
    if number is None or not math.isfinite(number):
        raise TrajkitError(f"{r.option} must be {'a whole number' if r.integer else 'a finite number'}, got "
                           f"{value!r}")
    return number


def int_list(spec: str, option: str) -> list[int]:
    """A comma-separated list of whole numbers (e.g. --seeds 0,1,2); anything else is one error naming the option."""
    try:
        values = [int(s) for s in spec.split(",") if s.strip()]
    except ValueError:
        raise TrajkitError(f"{option} must be integers separated by commas, got {spec!r}") from None
    if not values:
        raise TrajkitError(f"{option} names no value")
    return values
