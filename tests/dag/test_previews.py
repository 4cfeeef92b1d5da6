"""The Dagster UI as a planner reads it: every asset has kinds and a description, every value a preview."""

from __future__ import annotations

import numpy as np
import pandas as pd

from semplan_dag.artifacts import ArrayBundle, FileBundle
from semplan_dag.definitions import defs
from semplan_dag.previews import preview_metadata


def test_every_asset_has_kinds_and_a_description():
    graph = defs.resolve_asset_graph()
    keys = list(graph.get_all_asset_keys())
    assert len(keys) > 20
    missing = [k.to_user_string() for k in keys if not graph.get(k).kinds or not graph.get(k).description]
    assert missing == []
    assert {"semplan", "mission", "file"} <= set(graph.get(next(k for k in keys if k.path == ["flight_mission"])).kinds)


def test_previews_of_tables_bundles_and_files():
    df = pd.DataFrame({"x": np.arange(8.0), "y": np.arange(8.0) ** 0.5, "class": ["building"] * 5 + ["ground"] * 3,
                       "sortie": [1] * 4 + [2] * 4})
    m = preview_metadata(df)
    assert m["rows"] == 8 and "| building | 5 |" in m["per_class"].md_str
    assert m["preview"].md_str.count("\n") == 1 + 5  # header, rule, 5 rows
    assert m["plot"].md_str.startswith("![top view](data:image/png;base64,")
    b = preview_metadata(ArrayBundle(arrays={"face_labels": np.array([3, 3, 1])}, tables={"views": df}))
    assert b["views_rows"] == 8 and "| building | 2 |" in b["per_class"].md_str and "face_labels" in b["arrays"].md_str
    f = preview_metadata(FileBundle(files={"mission.plan": b"{}"}))
    assert "| mission.plan | 2 |" in f["files_written"].md_str
    assert preview_metadata(pd.DataFrame({"a": []}))["preview"].md_str == "(empty)"
