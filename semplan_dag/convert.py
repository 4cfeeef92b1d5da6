"""Conversions between semplan_ops values and stored artifacts (ArrayBundle / DataFrame)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from semplan_dag.artifacts import ArrayBundle

if TYPE_CHECKING:
    from semplan_ops.core.mesh_io import ProxyMesh


def mesh_to_bundle(mesh: ProxyMesh) -> ArrayBundle:
    arrays = {
        "vertices": mesh.vertices, "faces": mesh.faces, "face_colors": mesh.face_colors,
        "origin": mesh.origin, "input_face_index": mesh.input_face_index,
        "dropped_faces": np.asarray(mesh.dropped_faces, dtype=np.int64).reshape(-1, 3),
    }
    if mesh.gt_labels is not None:
        arrays["gt_labels"] = mesh.gt_labels
    return ArrayBundle(arrays=arrays, attrs={"n_input_faces": int(mesh.n_input_faces),
                                             "report": _plain(mesh.report)})


def bundle_to_mesh(bundle: ArrayBundle) -> ProxyMesh:
    # the mesh reader (and trimesh) is imported only where a mesh is used
    from semplan_ops.core.mesh_io import ProxyMesh

    return ProxyMesh(
        vertices=bundle["vertices"], faces=bundle["faces"], face_colors=bundle["face_colors"],
        origin=bundle["origin"], gt_labels=bundle.get("gt_labels"),
        input_face_index=bundle["input_face_index"], n_input_faces=int(bundle.attrs["n_input_faces"]),
        dropped_faces=bundle["dropped_faces"],
        report=dict(bundle.attrs.get("report", {})),
    )


def segments_to_artifacts(segments) -> ArrayBundle:
    """PlaneSegments -> bundle with `face_segment` (F,) and the `segments` table."""
    return ArrayBundle(arrays={"face_segment": np.asarray(segments.face_segment, dtype=np.int64)},
                       tables={"segments": segments.table()})


def _plain(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, (int, float, str, bool, list)) or v is None:
            out[k] = v
        elif isinstance(v, dict):
            out[k] = _plain(v)
        else:
            out[k] = str(v)
    return out


def shell_to_bundle(shell) -> ArrayBundle:
    return ArrayBundle(arrays={"elevation": shell.elevation, "origin_xy": np.asarray(shell.origin_xy)},
                       attrs={"cell_size": float(shell.cell_size), "base_z": float(shell.base_z)})


def bundle_to_shell(bundle: ArrayBundle):
    from semplan_ops.safety.shell import DSMShell

    return DSMShell(elevation=bundle["elevation"], cell_size=float(bundle.attrs["cell_size"]),
                    origin_xy=bundle["origin_xy"], base_z=float(bundle.attrs["base_z"]))


def building_heights(building_polygons) -> "pd.DataFrame":
    """building_id, base_z, top_z (m) of each Polyfit model, from its face vertices."""
    import pandas as pd

    if not len(building_polygons):
        return pd.DataFrame({"building_id": np.zeros(0, np.int64), "base_z": [], "top_z": []})
    z = [np.asarray(np.stack(v), dtype=np.float64)[:, 2] for v in building_polygons["vertices"]]
    per_face = pd.DataFrame({"building_id": building_polygons["building_id"].to_numpy(np.int64),
                             "lo": [a.min() for a in z], "hi": [a.max() for a in z]})
    g = per_face.groupby("building_id")
    return pd.DataFrame({"building_id": g.size().index.to_numpy(np.int64),
                         "base_z": g["lo"].min().to_numpy(), "top_z": g["hi"].max().to_numpy()})
