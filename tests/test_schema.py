"""The canonical table: round trip, validation naming the column, determinism, atomic writes."""

import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from trajkit.core.errors import TrajkitError
from trajkit.table.schema import COLUMNS, TrackTable, read_table, read_tables, write_table
from trajkit.table.stages import StageSettings, build_table


def small_table(n_agents=3, n=60, scene="s0", cart=False) -> TrackTable:
    f = np.arange(n)
    parts = []
    for a in range(n_agents):
        kind = "cart" if (cart and a == n_agents - 1) else "pedestrian"
        parts.append(pd.DataFrame({"dataset": "syn", "scene": scene, "agent_id": a, "agent_type": kind,
                                   "controlled": False, "t": f / 30.0, "x": a + 0.05 * f, "y": 0.02 * f}))
    return build_table(pd.concat(parts, ignore_index=True), StageSettings(), {"dataset": "syn"})


def test_round_trip_and_metadata(tmp_path):
    t = small_table()
    p = write_table(t, tmp_path / "a.parquet")
    back = read_table(p)
    assert list(back.df.columns) == list(COLUMNS)
    assert back.meta["schema_version"] == 1 and back.meta["dataset"] == "syn"
    np.testing.assert_array_equal(back.df["x"], t.df["x"])
    assert back.df["agent_type"].astype(str).eq("pedestrian").all()
    assert read_tables(tmp_path)[0].meta == back.meta
    schema = pq.read_schema(p)
    assert schema.field("agent_type").type == pa.dictionary(pa.int32(), pa.string())
    assert schema.field("fold").type == pa.int8()
    assert pq.ParquetFile(p).metadata.row_group(0).column(0).compression == "ZSTD"


def test_rewrite_is_byte_identical(tmp_path):
    a = write_table(small_table(), tmp_path / "a.parquet").read_bytes()
    b = write_table(small_table(), tmp_path / "b.parquet").read_bytes()
    assert a == b


def _rewrite(path, table: pa.Table):
    pq.write_table(table, path)


def test_refuses_file_with_wrong_column_type(tmp_path):
    p = write_table(small_table(), tmp_path / "a.parquet")
    tbl = pq.read_table(p)
    i = tbl.schema.get_field_index("frame")
    bad = tbl.set_column(i, pa.field("frame", pa.float64()), tbl.column("frame").cast(pa.float64()))
    _rewrite(tmp_path / "bad.parquet", bad.replace_schema_metadata(tbl.schema.metadata))
    with pytest.raises(TrajkitError, match="column 'frame' has type double, expected int64"):
        read_table(tmp_path / "bad.parquet")
    missing = tbl.drop_columns(["y_std"]).replace_schema_metadata(tbl.schema.metadata)
    _rewrite(tmp_path / "missing.parquet", missing)
    with pytest.raises(TrajkitError, match="missing column 'y_std'"):
        read_table(tmp_path / "missing.parquet")
    _rewrite(tmp_path / "plain.parquet", tbl.replace_schema_metadata({}))
    with pytest.raises(TrajkitError, match="not a trajkit track table"):
        read_table(tmp_path / "plain.parquet")
    meta = json.loads(tbl.schema.metadata[b"trajkit"])
    meta["schema_version"] = 99
    _rewrite(tmp_path / "v99.parquet", tbl.replace_schema_metadata({b"trajkit": json.dumps(meta)}))
    with pytest.raises(TrajkitError, match="schema version 99"):
        read_table(tmp_path / "v99.parquet")
    (tmp_path / "junk.parquet").write_bytes(b"not parquet at all")
    with pytest.raises(TrajkitError, match="not a readable Parquet file"):
        read_table(tmp_path / "junk.parquet")


def test_write_refuses_invalid_rows(tmp_path):
    t = small_table()
    t.df.loc[3, "agent_type"] = "pedestrian"
    t.df["agent_type"] = t.df["agent_type"].astype(str)
    t.df.loc[3, "agent_type"] = "unicorn"
    with pytest.raises(TrajkitError, match="column 'agent_type' holds unknown type"):
        write_table(t, tmp_path / "x.parquet")
    t = small_table()
    t.df.loc[0, "x"] = np.nan
    with pytest.raises(TrajkitError, match="column 'x' holds NaN"):
        write_table(t, tmp_path / "x.parquet")
    assert not list(tmp_path.iterdir())  # nothing written, no temporary left


def test_interrupted_write_leaves_nothing(tmp_path, monkeypatch):
    t = small_table()
    write_table(t, tmp_path / "keep.parquet")
    before = (tmp_path / "keep.parquet").read_bytes()

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(pq, "write_table", boom)
    with pytest.raises(KeyboardInterrupt):
        write_table(small_table(n_agents=2), tmp_path / "keep.parquet")
    assert (tmp_path / "keep.parquet").read_bytes() == before  # old file untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.parquet"]


def test_type_exclusion_folds_and_standardisation():
    t = small_table(n_agents=3, n=300, cart=False)
    df = t.df
    assert sorted(df["fold"].unique()) == [0, 1, 2, 3, 4]
    # folds are contiguous time blocks of equal length
    spans = df.groupby("fold")["frame"].agg(["min", "max"])
    assert (spans["min"].to_numpy()[1:] > spans["max"].to_numpy()[:-1]).all()
    train = df[df["fold"] != 4]
    assert t.mean == pytest.approx(train[["x", "y"]].mean().to_numpy())
    assert t.meta["standardisation"]["fitted_on_folds"] == [0, 1, 2, 3]
    np.testing.assert_allclose(df["x_std"], (df["x"] - t.mean[0]) / t.std[0])

    f = np.arange(300)
    peds = pd.DataFrame({"dataset": "syn", "scene": "s", "agent_id": 0, "agent_type": "pedestrian",
                         "controlled": False, "t": f / 30.0, "x": 0.05 * f, "y": 0.0})
    cart_f = np.arange(100, 160)
    cart = pd.DataFrame({"dataset": "syn", "scene": "s", "agent_id": 1, "agent_type": "cart",
                         "controlled": False, "t": cart_f / 30.0, "x": 1.0, "y": 1.0})
    t2 = build_table(pd.concat([peds, cart]), StageSettings(exclude_types=("cart",)))
    assert "cart" not in set(t2.df["agent_type"].astype(str))
    gone = set(range(50, 80))  # the cart's 15 Hz steps
    assert gone.isdisjoint(set(t2.df["frame"]))
    assert t2.meta["dropped"]["frames_with_excluded_types"] == 30
