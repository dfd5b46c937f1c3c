"""`trajkit train --ddp` under torchrun (trajkit.models.ddp): 2 gloo ranks give the validation curve of one process
with the same global batch; rank 0 alone writes under --out (an audit hook in every rank records its writes); a run
killed mid-training resumes from its checkpoint; a rank that fails stops every rank; --ddp without torchrun, or with
--workers, is one line and exit code 2."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner
from helpers_tables import synthetic_table

from trajkit.cli import main
from trajkit.core.errors import TrajkitError
from trajkit.models import ddp
from trajkit.models.training import TrainConfig, read_log
from trajkit.table.schema import write_table

SMALL = """[model]
embed = 16
edge_hidden = 16
node_hidden = 16
att_dim = 8
[train]
batch_size = 32
max_val_windows = 32
patience = 0
max_edges = 150
"""
"""A small RRNN-Vel (the same code as the full-size one) with the settings of tests/test_training_workers.py:
max_edges = 150 splits most batches into passes, so each rank's passes are covered too."""

LAUNCHER = r'''
"""One torchrun rank of `trajkit train`, recording every write it makes under --out (an audit hook)."""
import os, sys
rank = os.environ["RANK"]
args = sys.argv[1:]
out = os.path.abspath(args[args.index("--out") + 1])
audit = os.environ["TEST_AUDIT_DIR"]
if os.environ.get("TEST_BAD_DATA_RANK") == rank:
    args[args.index("--data") + 1] += "-missing"
with open(os.path.join(audit, f"pid{rank}"), "w") as f:
    f.write(str(os.getpid()))
log = open(os.path.join(audit, f"writes{rank}.jsonl"), "a", buffering=1)
WRITE = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_APPEND | os.O_TRUNC
PATH_EVENTS = {"os.mkdir": 0, "os.remove": 0, "os.rmdir": 0, "os.truncate": 0, "os.rename": 1, "shutil.rmtree": 0}

def hook(event, a):
    if event == "open":
        if not (isinstance(a[2], int) and a[2] & WRITE):
            return
        path = a[0]
    elif event in PATH_EVENTS:
        path = a[PATH_EVENTS[event]]
    else:
        return
    try:
        path = os.path.abspath(os.fsdecode(path))
    except TypeError:  # a file descriptor
        return
    if path == out or path.startswith(out + os.sep):
        log.write(event + " " + path + "\n")

sys.addaudithook(hook)
sys.argv = ["trajkit", *args]
from trajkit.cli import main
from trajkit.core.errors import TrajkitError
main()
'''

GLOBAL = ["--max-train-windows", "96", "--obs", "8", "--pred", "8"]
"""The same windows and global batch (32, from SMALL) for one process and for 2 ranks."""


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """A table folder, the small config, the launcher, and the curve and weights of 3 epochs in one process."""
    d = tmp_path_factory.mktemp("ddp")
    (d / "table").mkdir()
    write_table(synthetic_table(n_scenes=2, n_agents=5, duration_s=40, seed=7, robot=True), d / "table" / "t.parquet")
    (d / "small.toml").write_text(SMALL)
    (d / "launch.py").write_text(LAUNCHER)
    one = d / "one"
    r = CliRunner().invoke(main, _args(d, one, "--epochs", "3"))
    assert r.exit_code == 0, r.output
    return d, read_log(one), torch.load(one / "weights.pt")


def _args(d: Path, out: Path, *extra: str) -> list[str]:
    """`trajkit train` arguments for the small RRNN-Vel on the fixture's table."""
    return ["train", "--model", "rrnn_vel", "--data", str(d / "table"), "--config", str(d / "small.toml"),
            "--out", str(out), *GLOBAL, *extra]


def _torchrun(d: Path, audit: Path, args: list[str], env: dict[str, str] | None = None,
              monitor_s: float = 0.1) -> subprocess.Popen:
    """Start `torchrun --standalone --nproc-per-node 2 launch.py ARGS --ddp` (each rank audited into `audit`;
    torchrun checks on its ranks every `monitor_s` seconds and ends the others once one has exited)."""
    audit.mkdir(exist_ok=True)
    full_env = {**os.environ, "OMP_NUM_THREADS": "1", "TEST_AUDIT_DIR": str(audit), "TRAJKIT_DDP_TIMEOUT_S": "60",
                **(env or {})}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
           "--monitor-interval", str(monitor_s), str(d / "launch.py"), *args, "--ddp"]
    return subprocess.Popen(cmd, env=full_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen, timeout: float = 120) -> tuple[int, str, str]:
    """Wait for a torchrun run: (exit code, stdout, stderr)."""
    stdout, stderr = proc.communicate(timeout=timeout)
    return proc.returncode, stdout, stderr


def _writes(audit: Path, rank: int) -> list[str]:
    """What rank `rank` wrote under --out (the audit hook's lines)."""
    path = audit / f"writes{rank}.jsonl"
    return path.read_text().splitlines() if path.exists() else []


def _same_curve(a: list[dict], b: list[dict]) -> None:
    """Two training histories agree: losses to 1e-5 relative, the same best epochs and window counts.

    Why 1e-5: the ranks compute the same float32 operations on the same windows; only the order of the sums
    differs (each rank's passes, then a float64 all-reduce, instead of one process's passes), about 1e-7 relative
    per step; over 9 Adam steps the losses were measured 3e-8 apart. A wrong split (a window dropped or counted
    twice, a rank stepping on its own half) moves them by 1e-3 or more."""
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert math.isclose(x["train_loss"], y["train_loss"], rel_tol=1e-5), (x, y)
        assert math.isclose(x["val_loss"], y["val_loss"], rel_tol=1e-5), (x, y)
        # rank 0's roll-out validation, broadcast: that of one process on (to float order) the same weights
        assert all(math.isclose(x[f], y[f], rel_tol=1e-4) for f in ("rollout_ade", "rollout_fde", "rollout_nll"))
        assert (x["best"], x["train_windows"], x["val_windows"]) == (y["best"], y["train_windows"], y["val_windows"])
        assert (x["select"], x["rollout_agents"]) == (y["select"], y["rollout_agents"])


def test_two_ranks_train_like_one_process_and_only_rank0_writes(setup):
    d, curve, weights = setup
    out, audit = d / "two", d / "audit-two"
    rc, stdout, stderr = _finish(_torchrun(d, audit, _args(d, out, "--epochs", "3")))
    assert rc == 0, stderr
    _same_curve(curve, read_log(out))
    for k, v in torch.load(out / "weights.pt").items():
        torch.testing.assert_close(v, weights[k], rtol=1e-4, atol=1e-5, msg=k)
    assert {p.name for p in out.iterdir()} == {"model.json", "weights.pt", "checkpoint.pt", "train_log.jsonl"}
    assert stdout.count("saved to") == 1  # rank 0's summary only
    assert _writes(audit, 0) and not _writes(audit, 1), _writes(audit, 1)
    assert all(str(out) in w for w in _writes(audit, 0))


def _alive(pid: int) -> bool:
    """Whether process `pid` still runs (a zombie waiting to be reaped does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


def test_killed_run_resumes_from_its_checkpoint(setup):
    d, curve, _ = setup
    out, audit = d / "killed", d / "audit-killed"
    proc = _torchrun(d, audit, _args(d, out, "--epochs", "50"))
    try:
        deadline = time.monotonic() + 120
        while not ((out / "train_log.jsonl").exists() and read_log(out)):  # the first epoch's checkpoint and log
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1] if proc.poll() else ""
            time.sleep(0.02)
        pids = [int((audit / f"pid{r}").read_text()) for r in (0, 1)]
        for pid in [*pids, proc.pid]:  # the whole launch, as a lost machine: no rank gets to clean up
            os.kill(pid, signal.SIGKILL)
    finally:
        proc.communicate(timeout=30)
    deadline = time.monotonic() + 30
    while any(_alive(p) for p in pids):
        assert time.monotonic() < deadline, "a rank outlived SIGKILL"
        time.sleep(0.05)
    before = read_log(out)
    assert 1 <= len(before) < 3 and not (out / "model.json").exists(), before
    rc, stdout, stderr = _finish(_torchrun(d, audit, _args(d, out, "--epochs", "3", "--resume")))
    assert rc == 0, stderr
    after = read_log(out)
    assert after[:len(before)] == before  # the epochs before the kill are kept as they were
    _same_curve(curve, after)  # and the resumed epochs are those of an uninterrupted run
    assert _writes(audit, 0) and not _writes(audit, 1), _writes(audit, 1)


def test_a_failing_rank_stops_every_rank(setup):
    d, _, _ = setup
    out, audit = d / "failed", d / "audit-failed"
    t0 = time.monotonic()
    # torchrun looks every 2 s, so it does not end rank 0 before rank 0 has printed the error it got from rank 1
    rc, _, stderr = _finish(_torchrun(d, audit, _args(d, out, "--epochs", "3"), env={"TEST_BAD_DATA_RANK": "1"},
                                      monitor_s=2), timeout=60)
    assert rc != 0 and time.monotonic() - t0 < 60
    lines = [ln for ln in stderr.splitlines() if ln.startswith("trajkit: error:")]
    assert len(lines) == 2 and all(f"rank 1: {d / 'table'}-missing" in ln for ln in lines), stderr  # both ranks
    assert not out.exists()  # rank 0 read its table, but writes nothing once another rank failed
    assert not _writes(audit, 0) and not _writes(audit, 1)


@pytest.mark.parametrize("missing", ddp.ENV_VARS)
def test_ddp_without_torchrun_names_the_missing_variable(setup, monkeypatch, missing):
    d, _, _ = setup
    for name, value in zip(ddp.ENV_VARS, ("0", "1", "0", "127.0.0.1", "29500"), strict=True):
        monkeypatch.setenv(name, value)
    monkeypatch.delenv(missing)
    r = CliRunner().invoke(main, [*_args(d, d / "no-env"), "--ddp"])
    assert r.exit_code == 2
    assert r.output.strip().splitlines() == [
        f"trajkit: error: --ddp needs the environment torchrun sets: {missing} is not set; launch with "
        f"`{ddp.LAUNCH}`"]
    assert not (d / "no-env").exists()


def test_ddp_with_workers_is_an_error(setup):
    d, _, _ = setup
    r = CliRunner().invoke(main, [*_args(d, d / "both"), "--ddp", "--workers", "2"])
    assert r.exit_code == 2 and r.output.startswith("trajkit: error: --ddp and --workers"), r.output
    assert not (d / "both").exists()


def test_ddp_does_not_change_the_cache_identity():
    assert TrainConfig(ddp=True).identity() == TrainConfig().identity()
    assert json.dumps(TrainConfig(ddp=True).resume_identity()) == json.dumps(TrainConfig().resume_identity())


def test_ddp_device_and_timeout_settings(setup, monkeypatch):
    d, _, _ = setup
    assert ddp.rank_device("cpu", 3) == torch.device("cpu")
    with pytest.raises(TrajkitError, match="each rank on cuda:LOCAL_RANK"):
        ddp.rank_device("cuda:1", 0)
    for name, value in zip(ddp.ENV_VARS, ("0", "1", "0", "127.0.0.1", "29500"), strict=True):
        monkeypatch.setenv(name, value)
    if not torch.cuda.is_available():  # checked before joining: no rank waits for this one
        r = CliRunner().invoke(main, [*_args(d, d / "gpu"), "--ddp", "--device", "cuda"])
        assert r.exit_code == 2 and "no CUDA device is available" in r.output, r.output
    monkeypatch.setenv("RANK", "1")
    with pytest.raises(TrajkitError, match="RANK=1 is not in 0..WORLD_SIZE-1"):
        ddp.environment()
    assert ddp.timeout().total_seconds() == ddp.DEFAULT_TIMEOUT_S
    monkeypatch.setenv(ddp.TIMEOUT_ENV, "soon")
    with pytest.raises(TrajkitError, match="not a number of seconds"):
        ddp.timeout()
