"""bench/gpu_train.sh's logic without a GPU (--device cpu): the campaign slice runs, and its state, status and
summary land in --out as a device call brings them back (at most 8 plain files, nothing in subfolders)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

from helpers_tables import synthetic_table

from trajkit.table.schema import write_table

REPO = Path(__file__).resolve().parents[1]


def test_gpu_train_dry_run_brings_back_the_campaign_slice(tmp_path):
    table = tmp_path / "table"
    write_table(synthetic_table(n_scenes=2, n_agents=4, duration_s=30, seed=2, robot=True), table / "t.parquet")
    camp = tmp_path / "c.toml"
    camp.write_text(f'[campaign]\nname = "dry"\nout = "{tmp_path / "state"}"\nresults = "{tmp_path / "kept"}"\n'
                    f'k = 2\nmax_test_windows = 8\n\n[[grid]]\nmodels = ["ctrv"]\ndatasets = {{ synth = "{table}" }}\n'
                    'horizons = [8]\n')
    out = tmp_path / "back"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("OUT", None)
    r = subprocess.run([str(REPO / "bench" / "gpu_train.sh"), "--device", "cpu", "--models", "", "--dut", "",
                        "--campaign", str(camp), "--only", "synth", "--budget-s", "120", "--out", str(out)],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    files = sorted(p.name for p in out.iterdir())
    assert all((out / f).is_file() for f in files) and len(files) <= 8
    assert {"gpu_train.json", "gpu_train.md", "gpu_train.log", "campaign_status.md",
            "campaign_slice.tar.gz"} <= set(files)
    assert "1 done" in (out / "campaign_status.md").read_text()
    with tarfile.open(out / "campaign_slice.tar.gz") as tar:
        assert "kept/ctrv@synth_h8_f0_s0/run.json" in tar.getnames()
    summary = json.loads((out / "gpu_train.json").read_text())
    assert summary["campaign"]["rc"] == 0 and not summary["campaign"]["stopped_at_deadline"]


def test_a_checkout_runs_without_being_installed(tmp_path):
    """A GPU machine's own python runs the checkout from PYTHONPATH alone (no editable install): the zoo and the
    pipelines are then read from the repository's top-level folders."""
    import site

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), *site.getsitepackages()])}
    r = subprocess.run([sys.executable, "-S", "-c", "from trajkit.models import registry; "
                        "from trajkit.core import resources; print(resources.folder('zoo')); "
                        "registry.load_config('rrnn_vel'); print(resources.available('pipelines')[:1])"],
                       capture_output=True, text=True, env=env, cwd=str(tmp_path), timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    folder, first = r.stdout.splitlines()
    assert folder == str(REPO / "zoo") and first == "['arath']"
