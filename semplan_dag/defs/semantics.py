"""Semantic segmentation stage (§3.3.2): segment features, the random-forest model, the labelled mesh."""


import hashlib
import json
from pathlib import Path

import dagster as dg
import numpy as np
import pandas as pd

from semplan_dag.artifacts import ArrayBundle
from semplan_dag.convert import bundle_to_mesh
from semplan_dag.defs.common import IO_MANAGER_KEY, kind_tags, ops_code_version, site_asset, table_preview, versioned
from semplan_dag.sites import SiteStore, file_version
from semplan_ops.core.labels import CLASS_NAMES
from semplan_ops.core.params import ModelParams


class ModelConfig(dg.ConfigurableResource):
    """Training of the semantic model: SUM-RF settings (ModelParams) and an optional folder of
    SUM-format training tiles (a user who downloaded SUM points `training_dir` there)."""

    training_dir: str = ""
    n_estimators: int = 200
    training_seeds: list[int] = list(ModelParams().training_seeds)
    tile_size_m: float = 200.0

    def params(self) -> ModelParams:
        return ModelParams(training_dir=self.training_dir, n_estimators=self.n_estimators,
                           training_seeds=tuple(self.training_seeds))

    def version(self) -> str:
        """Hash of the settings and of every training file's bytes."""
        files = sorted(Path(self.training_dir).glob("*.ply")) if self.training_dir else []
        blob = {"params": self.params().to_dict(), "tile_size_m": self.tile_size_m,
                "files": [(f.name, file_version(f)) for f in files]}
        return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:16]


@dg.observable_source_asset(group_name="inputs", tags=kind_tags("inputs", "mesh"),
                            description="Training tiles and settings of the semantic model (hash).")
def training_data(model_config: ModelConfig) -> dg.DataVersion:
    return dg.DataVersion(model_config.version())


@site_asset(group="semantics", params=("features",), ops=("segmentation.features",),
            description="Handcrafted features per plane segment (SUM random-forest features, §3.3.2, with water "
                        "and tile-normalised colour features; segmentation.features.FEATURE_COLUMNS).")
def segment_features(context: dg.AssetExecutionContext, sites: SiteStore, proxy_mesh: ArrayBundle,
                     plane_segments: ArrayBundle) -> dg.Output[pd.DataFrame]:
    # segmentation modules (scipy, sklearn) are imported by the steps that run them, not by every plan
    from semplan_ops.segmentation.features import segment_features as compute_segment_features

    mesh = bundle_to_mesh(proxy_mesh)
    table = compute_segment_features(mesh.vertices, mesh.faces, mesh.face_colors, plane_segments["face_segment"],
                                     plane_segments.tables["segments"], sites.params(context).features)
    return versioned(table, rows=len(table), columns=len(table.columns) - 1)


@dg.asset(group_name="semantics", io_manager_key=IO_MANAGER_KEY, deps=[training_data],
          kinds={"semplan", "semantics", "scikitlearn", "skops"},
          code_version=ops_code_version("segmentation.classify", "segmentation.features", "segmentation.planes", "synthetic.generator"),
          automation_condition=dg.AutomationCondition.eager(),
          description="Random forest (200 trees, depth 50, balanced classes) trained on domain-randomised "
                      "synthetic tiles of every site style (+ SUM-format tiles of SEMPLAN_TRAINING_DIR); saved "
                      "with skops. Metadata: per-class precision/recall/IoU on held-out synthetic tiles.")
def semantic_model(context: dg.AssetExecutionContext, model_config: ModelConfig):
    from semplan_ops.segmentation.classify import (
        build_training_set, evaluate_tiles, heldout_tiles, train_semantic_model, training_meshes, training_tile_params,
    )

    params = model_config.params()
    synth = training_tile_params(model_config.tile_size_m)
    tiles = training_meshes(params, synth)
    train = build_training_set(tiles)
    model = train_semantic_model(train.X, train.y, train.sample_weight, params)
    heldout = evaluate_tiles(model, heldout_tiles(params, synth))
    metrics = heldout["pooled"]
    context.add_output_metadata({
        "training_tiles": [t.name for t in tiles], "segments": len(train.y),
        "heldout_tiles": list(heldout["tiles"]), "heldout_accuracy": metrics["accuracy"],
        "heldout_raw_accuracy": metrics["raw_accuracy"],
        "heldout_iou": {name: m["iou"] for name, m in metrics["per_class"].items()},
        "heldout_per_class": dg.MetadataValue.md(_metrics_md(metrics)),
        "heldout_per_tile": dg.MetadataValue.md(_tiles_md(heldout["tiles"])),
    })
    return model


def _fmt(value) -> str:
    return "-" if value is None else f"{value:.3f}"


def _tiles_md(per_tile: dict) -> str:
    classes = sorted({c for m in per_tile.values() for c in m["per_class"]})
    rows = ["| tile | accuracy | " + " | ".join(f"IoU {c}" for c in classes) + " |", "|---" * (2 + len(classes)) + "|"]
    for name, m in per_tile.items():
        ious = [_fmt(m["per_class"][c]["iou"]) if c in m["per_class"] else "-" for c in classes]
        rows.append(f"| {name} | {_fmt(m['accuracy'])} | " + " | ".join(ious) + " |")
    return "\n".join(rows)


def _metrics_md(metrics: dict) -> str:
    rows = ["| class | precision | recall | IoU |", "|---|---|---|---|"]
    for name, m in metrics["per_class"].items():
        rows.append(f"| {name} | {_fmt(m['precision'])} | {_fmt(m['recall'])} | {_fmt(m['iou'])} |")
    return "\n".join(rows) + f"\n\naccuracy (area-weighted): {metrics['accuracy']:.3f}"


@site_asset(group="semantics", params=("classification",), ops=("segmentation.classify",),
            description="Per-face semantic labels (SUM codes) after the paper's post-processing.")
def segmented_mesh(context: dg.AssetExecutionContext, sites: SiteStore, proxy_mesh: ArrayBundle,
                   plane_segments: ArrayBundle, segment_features: pd.DataFrame, semantic_model) -> dg.Output[ArrayBundle]:
    from semplan_ops.segmentation.classify import label_metrics, postprocess_labels, predict_face_labels

    mesh = bundle_to_mesh(proxy_mesh)
    raw, segment_labels, proba = predict_face_labels(semantic_model, segment_features, plane_segments["face_segment"])
    relabelled = []
    labels = postprocess_labels(mesh.vertices, mesh.faces, raw, sites.params(context).classification, relabelled)
    areas = mesh.face_areas()
    table = pd.DataFrame({"segment_id": segment_features["segment_id"].to_numpy(np.int64),
                          "label": segment_labels.astype(np.int8),
                          "class": [CLASS_NAMES[int(c)] for c in segment_labels],
                          "confidence": proba.max(axis=1)})
    metadata = {f"area_{CLASS_NAMES[c]}_m2": float(areas[labels == c].sum()) for c in np.unique(labels)}
    metadata["relabelled_faces"] = int((labels != raw).sum())
    # building regions below the [classification] area / height thresholds, relabelled (none silently)
    metadata["building_regions_relabelled"] = len(relabelled)
    metadata["building_regions_relabelled_m2"] = float(sum(r["area_m2"] for r in relabelled))
    if relabelled:
        metadata["building_regions_relabelled_list"] = dg.MetadataValue.json(
            [{**r, "x": r["x"] + float(mesh.origin[0]), "y": r["y"] + float(mesh.origin[1])} for r in relabelled[:50]])
    if mesh.gt_labels is not None:
        metrics = label_metrics(labels, mesh.gt_labels, areas)
        metadata["accuracy"] = metrics["accuracy"]
        metadata["per_class"] = dg.MetadataValue.md(_metrics_md(metrics))
        metadata["confusion_m2"] = dg.MetadataValue.json({"classes": metrics["classes"], "matrix": metrics["confusion_m2"]})
    bundle = ArrayBundle(arrays={"face_labels": labels.astype(np.int8)}, tables={"segments": table})
    return versioned(bundle, **metadata, preview=table_preview(table))
