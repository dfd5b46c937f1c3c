"""The docs a newcomer reads first stay in step with the code: README.md names every model `trajkit models` lists,
and docs/architecture.md has every layer in its picture and its folders table and names every module."""

from __future__ import annotations

import re
from pathlib import Path

from trajkit.models import registry

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "trajkit"
ARCH = (ROOT / "docs" / "architecture.md").read_text()


def test_readme_names_every_registered_model() -> None:
    readme = (ROOT / "README.md").read_text()
    names = registry.names()
    assert {"ctrv", "red", "rrnn_vel", "rrnn_pos", "slstm"} <= set(names)
    missing = [n for n in names if f"`{n}`" not in readme]
    assert not missing, f"README.md does not name these models of `trajkit models`: {missing}"
    zoo = {p.stem for p in (ROOT / "zoo").glob("*.toml")}
    assert zoo == set(names), "every zoo config is a registered model and the other way round"


def test_architecture_has_every_layer_in_its_picture_and_table() -> None:
    picture = ARCH.split("```")[1]
    layers = sorted(p.name for p in PKG.iterdir() if (p / "__init__.py").is_file())
    assert {"core", "app", "cli", "models", "eval"} <= set(layers)
    assert not [n for n in layers if not re.search(rf"(?<![\w/]){n}/", picture)], "a layer missing from the picture"
    assert not [n for n in layers if f"| `trajkit/{n}/` |" not in ARCH], "a layer without a row in the table"


def test_architecture_names_every_module() -> None:
    mods = sorted(f.relative_to(PKG) for f in PKG.rglob("*.py") if len(f.relative_to(PKG).parts) > 1)
    unnamed = [str(m) for m in mods if m.stem != "__init__"
               and not re.search(rf"(?<![\w/]){re.escape(m.stem)}(?!\w)", ARCH)]
    assert not unnamed, f"docs/architecture.md does not name these modules (add each to its folder's row): {unnamed}"


def test_the_api_example_runs(tmp_path, capsys) -> None:
    """docs/api.md's example, executed as written on a generated table with a robot (TABLE, SCENE, AT replaced)."""
    from helpers_tables import synthetic_table

    from trajkit.table.schema import write_table

    write_table(synthetic_table(n_scenes=2, n_agents=4, duration_s=40, seed=3, robot=True), tmp_path / "t" /
                "t.parquet")
    text = (ROOT / "docs" / "api.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    for line, new in (('TABLE = "out/citr"', f'TABLE = "{tmp_path / "t"}"'),
                      ('SCENE, AT = "bidirection_normal_driving_01", 8.0', 'SCENE, AT = "scene0", 8.0')):
        assert line in code, line
        code = code.replace(line, new)
    exec(compile(code, "docs/api.md", "exec"), {})
    out = capsys.readouterr().out
    assert "predicted means (16, " in out and "ade_mean_fb" in out and "keep 0.00 mm" in out
