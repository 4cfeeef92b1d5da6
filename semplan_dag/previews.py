"""Readable previews of asset values for the Dagster UI: row counts, a Markdown head, per-class counts and a
small top-view plot, so a planner sees what a materialization holds without code (issue 17).

`preview_metadata(value)` is called by `defs.common.versioned` for every asset; metadata an asset sets
itself wins over these defaults.
"""

from __future__ import annotations

import base64
import io

import dagster as dg
import numpy as np
import pandas as pd

from semplan_dag.artifacts import ArrayBundle, FileBundle
from semplan_ops.core.labels import CLASS_COLORS, CLASS_NAMES

#: Rows shown in a Markdown head; points drawn at most in a preview plot.
HEAD_ROWS = 5
PLOT_POINTS = 4000
_CLASS_HEX = {CLASS_NAMES[c]: "#%02x%02x%02x" % tuple(int(v) for v in rgb) for c, rgb in CLASS_COLORS.items()}


def preview_metadata(value) -> dict:
    """Default UI metadata of an asset value: DataFrame -> rows, preview (head), per_class (when it has a
    `class` column), plot (top view when it has x, y); ArrayBundle -> arrays (name, shape, dtype), rows of
    each table, per_class of `face_labels`; FileBundle -> files (name, size)."""
    if isinstance(value, pd.DataFrame):
        out = {"rows": len(value), "preview": _head(value)}
        if "class" in value.columns and len(value):
            out["per_class"] = dg.MetadataValue.md(_counts_md(value["class"].astype(str)))
        if {"x", "y"} <= set(value.columns) and len(value):
            out["plot"] = dg.MetadataValue.md(_top_view_md(value))
        return out
    if isinstance(value, ArrayBundle):
        rows = [f"| {k} | {tuple(a.shape)} | {a.dtype} |" for k, a in sorted(value.arrays.items())
                if isinstance(a, np.ndarray)]
        out = {"arrays": dg.MetadataValue.md("| array | shape | dtype |\n|---|---|---|\n" + "\n".join(rows))
               if rows else "(no arrays)"}
        for name, table in value.tables.items():
            out[f"{name}_rows"] = len(table)
        labels = value.arrays.get("face_labels")
        if isinstance(labels, np.ndarray) and labels.size:
            names = pd.Series(labels.reshape(-1)).map(lambda c: CLASS_NAMES.get(int(c), str(int(c))))
            out["per_class"] = dg.MetadataValue.md(_counts_md(names, "faces"))
        return out
    if isinstance(value, FileBundle):
        rows = [f"| {n} | {len(b):,} |" for n, b in sorted(value.files.items())]
        return {"files_written": dg.MetadataValue.md("| file | bytes |\n|---|---|\n" + "\n".join(rows))}
    return {}


def _head(df: pd.DataFrame) -> dg.MetadataValue:
    plain = df.head(HEAD_ROWS).drop(columns=[c for c in df.columns if df[c].dtype == object
                                             and len(df) and not isinstance(df[c].iloc[0], (str, int, float))])
    return dg.MetadataValue.md(plain.to_markdown(index=False, floatfmt=".3g") if len(df) else "(empty)")


def _counts_md(names: pd.Series, what: str = "rows") -> str:
    counts = names.value_counts()
    return f"| class | {what} |\n|---|---|\n" + "\n".join(f"| {k} | {int(v)} |" for k, v in counts.items())


def _top_view_md(df: pd.DataFrame) -> str:
    """A 3 x 3 inch PNG top view (x east, y north, LOCAL m) as a Markdown image: points coloured by class
    when there is a `class` column, a line per sortie when there is a `sortie` column."""
    # matplotlib is imported by the first plot, not by every plan that imports the asset definitions
    from matplotlib.figure import Figure

    step = max(1, len(df) // PLOT_POINTS)
    sub = df.iloc[::step]
    fig = Figure(figsize=(3, 3), dpi=80)
    ax = fig.add_subplot()
    if "sortie" in sub.columns:
        for s, g in sub.groupby("sortie", sort=True):
            ax.plot(g["x"], g["y"], lw=0.6, label=f"sortie {s}")
        # a fixed corner: "best" tests every candidate place against every plotted point
        ax.legend(fontsize=6, loc="upper right")
    if "class" in sub.columns:
        colours = sub["class"].astype(str).map(lambda c: _CLASS_HEX.get(c, "#777777"))
        ax.scatter(sub["x"], sub["y"], s=2, c=colours.tolist())
    elif "sortie" not in sub.columns:
        ax.scatter(sub["x"], sub["y"], s=2, c="#1f77b4")
    ax.set_aspect("equal", adjustable="datalim")
    ax.tick_params(labelsize=6)
    # fixed margins: tight_layout measures every label's text extent
    fig.subplots_adjust(left=0.14, right=0.97, bottom=0.1, top=0.97)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return f"![top view](data:image/png;base64,{base64.b64encode(buf.getvalue()).decode()})"
