"""Every command's numeric options with 0, -1 and a non-number: one line naming the option, exit code 2, no
traceback and nothing written; the ranges are trajkit.core.ranges' (the library raises the same message for its
Python callers), and every --device goes through the one device check."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import click
import pytest
import torch
from click.testing import CliRunner

from trajkit.cli import main
from trajkit.cli.base import Device, Ranged
from trajkit.core.errors import TrajkitError
from trajkit.core.ranges import RANGES, check_range

FAST_FAIL: dict[str, list[str]] = {
    "demo": ["--horizons", "abc"],  # checked before the first step
    "plan-loop": ["--model-dir", "{missing}"],
    "simulate herd": ["--out", "{tmp}/x"],  # a ROS1 bag's name must end in .bag
    "simulate herd-truth": ["--routes", "bad"],
    "simulate planted-truth": ["--out", "{file}"],  # a file, not a folder
}
"""Arguments that stop a command at its first check where a legal value of the walked option would otherwise let it
run (the simulators, the demo and plan-loop have no required input that could be missing)."""


def _commands(group: click.Group = main, prefix: str = "") -> Iterator[tuple[str, click.Command]]:
    """Every command of the CLI, by its name under `trajkit` ("simulate herd"), walking the groups."""
    for name, cmd in sorted(group.commands.items()):
        full = f"{prefix}{name}"
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, full + " ")
        else:
            yield full, cmd


COMMANDS = dict(_commands())
NUMERIC = [(name, p) for name, cmd in COMMANDS.items() for p in cmd.params
           if isinstance(p.type, (Ranged, click.types.IntParamType, click.types.FloatParamType))]


def _dummy(p: click.Parameter, tmp: Path) -> list[str]:
    """A value for a required parameter that a command cannot get far with: a missing path, or a name (a number
    for a numeric one, e.g. --at)."""
    if isinstance(p.type, Ranged):
        value = "1"
    elif isinstance(p.type, click.Choice):
        value = str(p.type.choices[0])
    elif isinstance(p.type, click.Path):
        value = str(tmp / ("out" if p.name == "out" else "missing"))
    else:
        value = "x"
    return [value] if isinstance(p, click.Argument) else [p.opts[0], value]


def _args(name: str, option: click.Option, value: str, tmp: Path) -> list[str]:
    """The command line of `name` with `option` set to `value`, its required parameters dummies."""
    cmd = COMMANDS[name]
    args = name.split()
    fast = [a.format(tmp=tmp, missing=tmp / "missing", file=tmp / "file.txt") for a in FAST_FAIL.get(name, [])]
    for p in cmd.params:
        if p.required and p is not option and not (isinstance(p, click.Option) and p.opts[0] in fast):
            args += _dummy(p, tmp)
    return args + fast + [option.opts[0], value]


def _illegal_message(option: click.Option, value: str) -> str | None:
    """The library's message for `value` of the option, None where the value is legal."""
    try:
        check_range(option.type.range_name, value)
    except TrajkitError as e:
        return str(e)
    return None


def test_the_walk_finds_the_numeric_options_of_every_command():
    assert {"train", "evaluate", "bench", "simulate herd", "plan-loop", "campaign run"} <= set(COMMANDS)
    assert len(NUMERIC) > 50 and ("train", "--epochs") in {(n, p.opts[0]) for n, p in NUMERIC}


@pytest.mark.parametrize("name,option", NUMERIC, ids=[f"{n}:{p.opts[0]}" for n, p in NUMERIC])
def test_every_numeric_option_has_its_named_range(name, option):
    """No bare int or float: each option's rule is the one of trajkit.core.ranges, and its message names it."""
    assert isinstance(option.type, Ranged), f"{name} {option.opts[0]}: use base.ranged(...), not {option.type!r}"
    assert RANGES[option.type.range_name].option in option.opts, (name, option.opts, option.type.range_name)
    if isinstance(option.default, (int, float)):  # the default itself is legal
        check_range(option.type.range_name, option.default)


@pytest.mark.parametrize("name,option", NUMERIC, ids=[f"{n}:{p.opts[0]}" for n, p in NUMERIC])
def test_zero_minus_one_and_a_non_number_stop_cleanly(name, option, tmp_path):
    (tmp_path / "file.txt").write_text("x")
    before = sorted(tmp_path.rglob("*"))
    for value in ("0", "-1", "abc"):
        r = CliRunner().invoke(main, _args(name, option, value, tmp_path))
        shown = f"trajkit {name} {option.opts[0]} {value}: {r.output}"
        assert r.exception is None or isinstance(r.exception, SystemExit), shown
        assert r.exit_code == 2 and "Traceback" not in r.output, shown
        assert sorted(tmp_path.rglob("*")) == before, f"{shown}: wrote {sorted(tmp_path.rglob('*'))}"
        message = _illegal_message(option, value)
        if message is not None:  # refused at the command line, with the library's own message
            assert r.output == f"trajkit: error: {message}\n", shown
            assert option.opts[0] in r.output or option.opts[-1] in r.output, shown


DEVICE_COMMANDS = [n for n, cmd in COMMANDS.items() if any(p.name == "device" for p in cmd.params)]


def test_every_device_option_is_the_one_device_check():
    assert set(DEVICE_COMMANDS) >= {"train", "evaluate", "bench"}
    for name in DEVICE_COMMANDS:
        (p,) = [p for p in COMMANDS[name].params if p.name == "device"]
        assert isinstance(p.type, Device), name


@pytest.mark.parametrize("name", DEVICE_COMMANDS)
def test_an_unknown_or_absent_device_is_one_line(name, tmp_path):
    absent = "cuda:99" if torch.cuda.is_available() else "cuda"
    for device, words in (("gpu", "--device 'gpu' is not a device trajkit runs on"), ("mps", "not a device"),
                          (absent, "--device cuda")):
        r = CliRunner().invoke(main, _args(name, next(p for p in COMMANDS[name].params if p.name == "device"),
                                           device, tmp_path))
        assert r.exit_code == 2 and len(r.output.splitlines()) == 1 and words in r.output, (device, r.output)
        assert r.output.startswith("trajkit: error: ") and not list(tmp_path.iterdir()), r.output


def test_the_library_raises_the_same_messages_for_python_callers(tmp_path):
    from trajkit.app import evaluate_named, train_named
    from trajkit.eval.evaluation import evaluate_model
    from trajkit.models import registry
    from trajkit.models.device import check_device
    from trajkit.models.training import TrainConfig, train_config_for
    from trajkit.table.windows import WindowSet

    cli = CliRunner().invoke(main, ["train", "--model", "red", "--data", "x", "--out", "o", "--epochs", "0"]).output
    with pytest.raises(TrajkitError) as e:
        TrainConfig(epochs=0).check()
    assert cli == f"trajkit: error: {e.value}\n"
    for kw, word in (({"epochs": 0}, "--epochs must be at least 1"), ({"batch_size": 0}, "--batch-size"),
                     ({"seed": -1}, "--seed"), ({"device": "gpu"}, "--device 'gpu'")):
        with pytest.raises(TrajkitError, match=word):
            train_config_for("red", registry.load_config("red"), **kw)
        with pytest.raises(TrajkitError, match=word):  # before reading the data or writing --out
            train_named("red", tmp_path / "missing", 12, 8, tmp_path / "out", **kw)
    assert not list(tmp_path.iterdir())
    with pytest.raises(TrajkitError, match="--batch-size must be at least 1"):  # (was a ZeroDivisionError)
        WindowSet.n_batches([1, 2], 0)  # type: ignore[arg-type]
    with pytest.raises(TrajkitError, match=r"--k must be >= 0"):
        evaluate_model(None, None, k=-1)  # type: ignore[arg-type]
    with pytest.raises(TrajkitError, match="--device 'gpu'"):
        evaluate_named("ctrv", tmp_path / "missing", device="gpu")
    with pytest.raises(TrajkitError, match="--device 'gpu'"):
        registry.get("red")().to("gpu")
    assert check_device("cpu") == torch.device("cpu")


@pytest.mark.parametrize("value,words", [("abc", "must be a whole number, got 'abc'"), ("2.5", "whole number"),
                                         ("3", None)])
def test_ranges_convert_text_and_refuse_what_is_not_a_number(value, words):
    if words is None:
        assert check_range("epochs", value) == 3
        return
    with pytest.raises(TrajkitError, match=words):
        check_range("epochs", value)
    with pytest.raises(TrajkitError, match="--robot-radius must be a finite number"):
        check_range("robot_radius", "nan")
    assert check_range("robot_radius", "0.25") == 0.25 and check_range("max_windows", None) is None


def test_table1_of_something_that_is_neither_folder_nor_file_says_so():
    r = CliRunner().invoke(main, ["table1", "/dev/null"])
    assert r.exit_code == 2 and r.output.startswith("trajkit: error: /dev/null: not a bench report, neither a folder")
    assert "table1.json" in r.output and "Not a directory" not in r.output
