"""Mesh stage: `proxy_mesh` (load + validate) and `plane_segments` (§3.3.1 region growing)."""


import dagster as dg

from semplan_dag.artifacts import ArrayBundle
from semplan_dag.convert import bundle_to_mesh, mesh_to_bundle, segments_to_artifacts
from semplan_dag.defs.common import site_asset, table_preview, versioned
from semplan_dag.sites import SiteStore


@site_asset(group="mesh", params=("mesh",), ops=("core.mesh_io",), deps=["site_mesh"],
            description="The validated proxy mesh: vertices relative to a float64 origin, faces, colours (texture "
                        "mean per triangle where textured; colour_source says which), labels.")
def proxy_mesh(context: dg.AssetExecutionContext, sites: SiteStore) -> dg.Output[ArrayBundle]:
    from semplan_ops.core.mesh_io import load_mesh

    site = sites.site(context)
    mesh = load_mesh(site.mesh, sites.params(context).mesh)
    metadata = {k: v for k, v in mesh.report.items() if isinstance(v, (int, float, str))}
    metadata.update(source=str(site.mesh), n_vertices=len(mesh.vertices), n_faces=len(mesh.faces),
                    origin=[float(v) for v in mesh.origin], has_ground_truth=mesh.gt_labels is not None,
                    colour_source=mesh.colour_source, texture_files=list(mesh.report.get("texture_files", [])),
                    colour_source_faces=dg.MetadataValue.json(mesh.report.get("colour_source_faces", {})))
    return versioned(mesh_to_bundle(mesh), **metadata)


@site_asset(group="mesh", params=("segmentation",), ops=("segmentation.planes",),
            description="Plane segments (§3.3.1): per-face segment id and one row per segment.")
def plane_segments(context: dg.AssetExecutionContext, sites: SiteStore,
                   proxy_mesh: ArrayBundle) -> dg.Output[ArrayBundle]:
    from semplan_ops.segmentation.planes import segment_planes

    mesh = bundle_to_mesh(proxy_mesh)
    segments = segment_planes(mesh.vertices, mesh.faces, mesh.face_colors,
                              sites.params(context).segmentation)
    bundle = segments_to_artifacts(segments)
    table = segments.table()
    return versioned(bundle, n_segments=int(segments.n_segments), n_faces=len(mesh.faces),
                     largest_segment_faces=int(table["face_count"].max()) if len(table) else 0,
                     preview=table_preview(table.sort_values("area", ascending=False)))
