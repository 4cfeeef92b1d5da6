"""Semantic classification of plane segments with a random forest, and its post-processing (§3.3.2).

The paper follows Gao et al.'s SUM RF: one sample per plane segment, the features of
`semplan_ops.segmentation.features` (SUM's 44 plus water and tile-normalised colour features, less the
absolute height, which depends on the vertical datum), a 200-tree forest of depth <= 50 with class
balancing, labels folded to the planner's five classes (`semplan_ops.core.labels`). It is trained on domain-randomised synthetic tiles of every site style
(`semplan_ops.synthetic`: palettes, shading, texture noise, mesh resolution, slope, tree shapes,
building types and water bodies vary from tile to tile) and optionally on real SUM-format tiles. A segment's training label is the area-majority label of
its faces; samples are weighted by segment area, so the forest optimises the area-weighted accuracy
that is reported. Models are stored with skops and only loaded when every type in the file is a
scikit-learn or numpy type (never an arbitrary pickle). The post-processing removes building regions
that are too small or too flat to be buildings and lets tiny isolated regions take their neighbours'
label.
"""

from __future__ import annotations

import dataclasses
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np
import pandas as pd
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from sklearn.ensemble import RandomForestClassifier

from semplan_ops.segmentation.features import _tile_weighted_median, segment_features
from semplan_ops.core.geometry import face_adjacency_pairs, face_areas
from semplan_ops.core.labels import BUILDING, CLASS_CODES, CLASS_NAMES, GROUND, UNCLASSIFIED, fold_sum_labels
from semplan_ops.core.mesh_io import load_mesh
from semplan_ops.core.params import (ClassificationParams, FeatureParams, MeshParams, ModelParams,
                                     SegmentationParams, SynthParams)
from semplan_ops.segmentation.planes import segment_planes
from semplan_ops.synthetic.generator import generate_site
from semplan_ops.core.errors import InputError

#: Number of planner class codes (0 unclassified .. 4 water); probability columns follow these codes.
N_CLASSES = len(CLASS_CODES)
#: Ponds per 200 m synthetic training tile (styles that place ponds by count).
_TRAINING_PONDS = 3
#: A labelled training tile teaches at any size: no minimum face count (a site to plan needs one).
_TRAINING_TILE_MESH = MeshParams(min_faces=1)
#: Module prefixes of the types a model file may contain.
_TRUSTED_PREFIXES = ("sklearn.", "numpy.")
#: Feature columns the forest never sees: they depend on the mesh's vertical datum, not on the surface. A
#: segment's absolute mean height moves with the site's altitude (a UTM site carries its altitude, real
#: data sit at any height above the datum), while every training tile lies near z = 0: with it, a harbour
#: site lifted by 10 m had its quays labelled building and its three buildings merged into one region
#: (building IoU 1.00 -> 0.57). Heights reach the forest relative to the ground (relative_elevation,
#: elevation_rel_*, and TILE_HEIGHT_FEATURE), which a datum shift does not change.
DATUM_DEPENDENT_FEATURES = ("mean_height",)
#: The forest's datum-free stand-in for mean_height (`model_features`): the segment's mean height above the
#: tile's ground level, the area-weighted median over its segments of the local ground level under them
#: (mean_height - relative_elevation), m. Without any absolute height the unseen synthetic street tile 9520
#: fell from accuracy 0.97 to 0.90 (bench/bench_classify.py).
TILE_HEIGHT_FEATURE = "height_above_tile_ground"


@dataclass(frozen=True)
class LabelledTile:
    """One training tile: vertices (V, 3) LOCAL m, faces (F, 3) int64, face_colors (F, 3) RGB in [0, 1],
    face_labels (F,) int8 planner codes (SUM labels already folded)."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    face_colors: np.ndarray
    face_labels: np.ndarray


class TrainingSet(NamedTuple):
    """Per-segment samples of all tiles: X (N, n_features) DataFrame of features, y (N,) int8 planner codes,
    sample_weight (N,) segment area m^2, tile (N,) tile name of each sample."""

    X: pd.DataFrame
    y: np.ndarray
    sample_weight: np.ndarray
    tile: np.ndarray


def segment_labels_from_faces(face_segment: np.ndarray, face_labels: np.ndarray, face_areas: np.ndarray,
                              n_segments: int | None = None) -> np.ndarray:
    """Area-majority planner label (K,) int8 of each segment from face_segment (F,), face_labels (F,)
    planner codes and face_areas (F,) m^2. K = n_segments or max(face_segment) + 1; segments without
    faces get UNCLASSIFIED."""
    face_segment = np.asarray(face_segment, dtype=np.int64)
    face_labels = np.asarray(face_labels, dtype=np.int64)
    if face_labels.shape != face_segment.shape or np.shape(face_areas) != face_segment.shape:
        raise InputError(f"segment_labels_from_faces: face_segment {face_segment.shape}, face_labels "
                            f"{face_labels.shape} and face_areas {np.shape(face_areas)} must have the same shape")
    if face_labels.size and (face_labels.min() < 0 or face_labels.max() >= N_CLASSES):
        raise InputError(f"segment_labels_from_faces: labels must be planner codes 0..{N_CLASSES - 1}; "
                            "fold SUM labels with labels.fold_sum_labels first")
    k = int(n_segments if n_segments is not None else face_segment.max() + 1)
    votes = np.bincount(face_segment * N_CLASSES + face_labels, weights=np.asarray(face_areas, dtype=np.float64),
                        minlength=k * N_CLASSES).reshape(k, N_CLASSES)
    # A tiny epsilon vote keeps face-count majority for zero-area segments instead of defaulting to 0.
    votes += 1e-12 * np.bincount(face_segment * N_CLASSES + face_labels, minlength=k * N_CLASSES).reshape(k, N_CLASSES)
    return np.argmax(votes, axis=1).astype(np.int8)


def training_tile_params(size_m: float = 200.0) -> SynthParams:
    """Synthetic training-tile settings for a size_m x size_m site: the generator's default densities
    (buildings, trees, cars per m^2 of the 200 m default site) scaled to the tile area, so small tiles
    still fit their buildings with the default gaps. The default 200 m is the generator's own default site
    (6 buildings incl. a tower): smaller tiles hold too few roof types (150 m tiles with 3 buildings
    left pitched tile roofs under-represented: demo building IoU 0.94 instead of 1.00). Water bodies:
    `_TRAINING_PONDS` per 200 m tile (at least 1) where the style places ponds by count, since a forest
    that saw a dozen water segments learns water from colour instead of its level, rising rim."""
    base = SynthParams()
    scale = (size_m / base.size_m) ** 2
    return SynthParams(size_m=float(size_m), n_buildings=max(1, round(base.n_buildings * scale)),
                       n_trees=round(base.n_trees * scale), n_cars=round(base.n_cars * scale),
                       n_water=max(1, round(_TRAINING_PONDS * scale)))


def synthetic_tile(seed: int, style: str, randomise: bool, synth_params: SynthParams | None = None) -> LabelledTile:
    """One labelled synthetic tile: generate_site(seed) in `style`, domain-randomised when `randomise`,
    with `synth_params` (default `training_tile_params()`). Named "synthetic-<style>-<seed>"."""
    base = synth_params or training_tile_params()
    site = generate_site(int(seed), dataclasses.replace(base, style=style, randomise=bool(randomise)))
    return LabelledTile(f"synthetic-{style}-{seed}", np.asarray(site.vertices, np.float64),
                        np.asarray(site.faces, np.int64), np.asarray(site.face_colors, np.float64),
                        fold_sum_labels(site.labels))


def heldout_tiles(params: ModelParams = ModelParams(), synth_params: SynthParams | None = None) -> list[LabelledTile]:
    """The held-out synthetic tiles: one per style the training tiles use (the first
    min(len(training_seeds), len(training_styles)) styles, at least one), seeds heldout_seed,
    heldout_seed + 1, ... (never training seeds: ModelParams checks), randomised as the training tiles."""
    n = max(1, min(len(params.training_seeds), len(params.training_styles)))
    return [synthetic_tile(params.heldout_seed + i, style, params.randomise, synth_params)
            for i, style in enumerate(params.training_styles[:n])]


def training_meshes(params: ModelParams = ModelParams(), synth_params: SynthParams | None = None) -> list[LabelledTile]:
    """The training tiles: one synthetic site per `params.training_seeds`, the i-th in style
    `params.training_styles[i % n]`, domain-randomised when `params.randomise` (`synthetic_tile` with
    `synth_params`, default `training_tile_params()`, a 200 m tile) and, when `params.training_dir` is
    set, every `*.ply` in it read as a SUM-format tile (labels folded: vehicle -> ground, boat -> water).

    Raises InputError when the folder does not exist, holds no tile with classified labels (labels
    outside SUM's range are warned about and read as unclassified), or a tile cannot be read; and when
    there is no tile at all.
    """
    styles = params.training_styles
    tiles = [synthetic_tile(int(seed), styles[i % len(styles)], params.randomise, synth_params)
             for i, seed in enumerate(params.training_seeds)]
    if params.training_dir:
        folder = Path(params.training_dir)
        if not folder.is_dir():
            raise InputError(f"[model] training_dir = {params.training_dir!r}: folder does not exist; "
                                    "point it at a folder of SUM-format .ply tiles or leave it empty")
        n_labelled = 0
        for path in sorted(folder.glob("*.ply")):
            try:
                mesh = load_mesh(path, _TRAINING_TILE_MESH)
            except InputError as exc:  # unreadable or inconsistent tile
                raise InputError(f"training tile {path}: {exc}") from exc
            if mesh.gt_labels is None or not (mesh.gt_labels != UNCLASSIFIED).any():
                continue
            tiles.append(LabelledTile(path.name, mesh.vertices, mesh.faces,
                                      np.asarray(mesh.face_colors, np.float64), np.asarray(mesh.gt_labels, np.int8)))
            n_labelled += 1
        if n_labelled == 0:
            raise InputError(f"[model] training_dir = {params.training_dir!r}: no labelled SUM-format .ply "
                                    "tile found (need a per-face 'label' property)")
    if not tiles:
        raise InputError("[model] no training tiles: set training_seeds or training_dir")
    return tiles


def model_features(features: pd.DataFrame) -> pd.DataFrame:
    """The forest's inputs of one tile from its `segment_features` table (K rows): the table without the
    `DATUM_DEPENDENT_FEATURES`, plus `TILE_HEIGHT_FEATURE` = mean_height minus the tile's ground level
    (area-weighted median of mean_height - relative_elevation, m), which a shift of the whole tile in z
    leaves unchanged."""
    out = features.drop(columns=[c for c in DATUM_DEPENDENT_FEATURES if c in features.columns])
    if {"mean_height", "relative_elevation", "area"} <= set(features.columns):
        height = features["mean_height"].to_numpy(np.float64)
        ground = height - features["relative_elevation"].to_numpy(np.float64)
        out[TILE_HEIGHT_FEATURE] = height - _tile_weighted_median(ground, features["area"].to_numpy(np.float64))
    return out


def build_training_set(tiles: Sequence[LabelledTile], seg_params: SegmentationParams = SegmentationParams(),
                       feat_params: FeatureParams = FeatureParams()) -> TrainingSet:
    """Plane segmentation (§3.3.1) + features of every tile (`model_features`), one sample per segment
    labelled with its faces' area-majority label, weighted by segment area (m^2)."""
    xs, ys, ws, names = [], [], [], []
    for tile in tiles:
        segs = segment_planes(tile.vertices, tile.faces, tile.face_colors, seg_params)
        table = segs.table()
        feats = segment_features(tile.vertices, tile.faces, tile.face_colors, segs.face_segment, table, feat_params)
        labels = segment_labels_from_faces(segs.face_segment, tile.face_labels,
                                           face_areas(tile.vertices, tile.faces), n_segments=len(table))
        ids = feats["segment_id"].to_numpy()
        xs.append(model_features(feats).drop(columns="segment_id"))
        ys.append(labels[ids])
        ws.append(feats["area"].to_numpy())
        names.append(np.full(len(ids), tile.name, dtype=object))
    if not xs:
        raise InputError("build_training_set: no tiles given")
    return TrainingSet(pd.concat(xs, ignore_index=True), np.concatenate(ys).astype(np.int8),
                       np.concatenate(ws), np.concatenate(names))


def train_semantic_model(X: pd.DataFrame, y: np.ndarray, sample_weight: np.ndarray | None = None,
                         params: ModelParams = ModelParams()) -> RandomForestClassifier:
    """Fit the SUM-RF random forest on X (N, n_features) DataFrame, y (N,) planner codes and optional
    sample_weight (N,) (segment areas, m^2). The `DATUM_DEPENDENT_FEATURES` columns are left out, so the
    labels do not change when the mesh is shifted in z. Feature names are kept in the model
    (`feature_names_in_`); `predict_face_labels` reads those columns only."""
    y = np.asarray(y)
    X = X.drop(columns=[c for c in DATUM_DEPENDENT_FEATURES if c in X.columns])
    if len(X) != len(y) or len(y) == 0:
        raise InputError(f"train_semantic_model: need as many labels as samples (> 0), got X {len(X)} and y {len(y)}")
    if len(np.unique(y)) < 2:
        raise InputError(f"train_semantic_model: training labels hold one class only ({np.unique(y).tolist()}); "
                                "the tiles need at least two classes")
    model = RandomForestClassifier(n_estimators=params.n_estimators, max_depth=params.max_depth,
                                   class_weight=None if params.class_weight == "none" else params.class_weight,
                                   max_samples=None if params.max_samples >= 1.0 else params.max_samples,
                                   n_jobs=2, random_state=params.random_state)
    model.fit(X, y, sample_weight=sample_weight)
    return model


def save_model(model: RandomForestClassifier, path: str | Path) -> None:
    """Write the model to `path` with skops (no pickle)."""
    import skops.io as sio  # ~2 s to import (its trusted-type registry): paid only when a model is written

    sio.dump(model, Path(path))


def load_model(path: str | Path) -> RandomForestClassifier:
    """Read a skops model file, trusting only scikit-learn and numpy types.

    Raises InputError when the file is missing, is not a skops file, contains any other type, or
    does not hold a RandomForestClassifier.
    """
    import skops.io as sio  # ~2 s to import: paid only when a model is read, not by every plan

    path = Path(path)
    if not path.is_file():
        raise InputError(f"model file {path} does not exist")
    try:
        untrusted = sio.get_untrusted_types(file=path)
    except (zipfile.BadZipFile, KeyError, ValueError, OSError) as exc:
        raise InputError(f"model file {path} is not a skops file ({exc}); re-train the model or give a "
                             "file written by semplan_ops.segmentation.classify.save_model") from exc
    foreign = [t for t in untrusted if not t.startswith(_TRUSTED_PREFIXES)]
    if foreign:
        raise InputError(f"model file {path} contains types that are not scikit-learn/numpy: {foreign[:5]}; "
                             "refusing to load it")
    model = sio.load(path, trusted=untrusted)
    if not isinstance(model, RandomForestClassifier):
        raise InputError(f"model file {path} holds a {type(model).__name__}, not a RandomForestClassifier")
    return model


def predict_face_labels(model: RandomForestClassifier, features: pd.DataFrame,
                        face_segment: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predict each segment's class and map it to faces.

    features: `segment_features` table (K rows, segment_id + the feature columns; `model_features` makes
    the model's inputs of it);
    face_segment (F,) int64 segment id of each face. Returns face_labels (F,) int8 planner codes,
    segment_labels (K,) int8 in the table's row order and proba (K, 5) float64 class probabilities
    with one column per planner code 0..4 (classes the model never saw get 0).
    """
    names = list(getattr(model, "feature_names_in_", []))
    features = model_features(features)
    missing = [c for c in names if c not in features.columns]
    if not names or missing:
        raise InputError(f"predict_face_labels: the features lack the model's columns {missing[:5]}; the model "
                            "was trained with other feature parameters - re-train it")
    face_segment = np.asarray(face_segment, dtype=np.int64)
    ids = features["segment_id"].to_numpy(dtype=np.int64)
    lookup = np.full(int(max(ids.max(), face_segment.max())) + 1, -1, dtype=np.int64)
    lookup[ids] = np.arange(len(ids))
    rows = lookup[face_segment]
    if (rows < 0).any():
        raise InputError("predict_face_labels: face_segment holds segment ids missing from the feature table")
    raw = model.predict_proba(features[names])
    proba = np.zeros((len(ids), N_CLASSES))
    proba[:, np.asarray(model.classes_, dtype=np.int64)] = raw
    segment_labels = np.argmax(proba, axis=1).astype(np.int8)
    return segment_labels[rows], segment_labels, proba


def evaluate_tile(model: RandomForestClassifier, tile: LabelledTile,
                  seg_params: SegmentationParams = SegmentationParams(),
                  feat_params: FeatureParams = FeatureParams(),
                  cls_params: ClassificationParams = ClassificationParams()) -> dict:
    """Segment, featurise, predict and post-process a labelled tile; `label_metrics` of the final face
    labels against tile.face_labels (area-weighted, m^2), plus "raw_accuracy" before post-processing."""
    segs = segment_planes(tile.vertices, tile.faces, tile.face_colors, seg_params)
    feats = segment_features(tile.vertices, tile.faces, tile.face_colors, segs.face_segment, segs.table(), feat_params)
    raw, _, _ = predict_face_labels(model, feats, segs.face_segment)
    final = postprocess_labels(tile.vertices, tile.faces, raw, cls_params)
    areas = face_areas(tile.vertices, tile.faces)
    metrics = label_metrics(final, tile.face_labels, areas)
    metrics["raw_accuracy"] = label_metrics(raw, tile.face_labels, areas)["accuracy"]
    return metrics


def evaluate_tiles(model: RandomForestClassifier, tiles: Sequence[LabelledTile],
                   seg_params: SegmentationParams = SegmentationParams(),
                   feat_params: FeatureParams = FeatureParams(),
                   cls_params: ClassificationParams = ClassificationParams()) -> dict:
    """`evaluate_tile` on each tile and pooled: {"tiles": {name: metrics}, "pooled": metrics of all
    tiles' faces together (area-weighted; per-class IoU over every tile's area of that class)}."""
    per_tile, confusion = {}, np.zeros((N_CLASSES, N_CLASSES))
    raw_correct = raw_total = 0.0
    for tile in tiles:
        m = evaluate_tile(model, tile, seg_params, feat_params, cls_params)
        per_tile[tile.name] = m
        confusion += np.asarray(m["confusion_m2"])
        raw_correct += (m["raw_accuracy"] or 0.0) * m["evaluated_area_m2"]
        raw_total += m["evaluated_area_m2"]
    pooled = metrics_from_confusion(confusion)
    pooled["raw_accuracy"] = raw_correct / raw_total if raw_total > 0 else None
    return {"tiles": per_tile, "pooled": pooled}


def _regions(n_faces: int, pairs: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Connected-component id (F,) over the adjacency pairs for which keep (P,) is True."""
    p = pairs[keep]
    graph = coo_matrix((np.ones(len(p)), (p[:, 0], p[:, 1])), shape=(n_faces, n_faces))
    return connected_components(graph, directed=False)[1]


def _neighbour_majority(region: np.ndarray, labels: np.ndarray, areas: np.ndarray, pairs: np.ndarray,
                        n_regions: int) -> tuple[np.ndarray, np.ndarray]:
    """Area-majority label (R,) of the faces bordering each region and whether it has any (R,) bool."""
    a, b = pairs[:, 0], pairs[:, 1]
    cross = region[a] != region[b]
    src = np.r_[region[a[cross]], region[b[cross]]]
    nb = np.r_[b[cross], a[cross]]
    votes = np.bincount(src * N_CLASSES + labels[nb], weights=areas[nb],
                        minlength=n_regions * N_CLASSES).reshape(n_regions, N_CLASSES)
    has = np.bincount(src, minlength=n_regions) > 0
    return np.argmax(votes, axis=1), has


def postprocess_labels(vertices: np.ndarray, faces: np.ndarray, face_labels: np.ndarray,
                       params: ClassificationParams = ClassificationParams(),
                       relabelled: list | None = None) -> np.ndarray:
    """The §3.3.2 threshold post-processing of per-face labels (F,) planner codes -> (F,) int8.

    1. Connected building regions (faces sharing edges) with area < min_building_area_m2 or height
       difference (max - min vertex z) < min_building_height_m take the area-majority label of the faces
       bordering them (ground when nothing borders them).
    2. Then every connected same-label region with area < min_region_area_m2 takes its neighbours'
       area-majority label (kept when it has no neighbours).
    vertices (V, 3) LOCAL m, faces (F, 3) int64. When `relabelled` is a list, one dict per building region
    of step 1 is appended (nothing is dropped silently): faces, area_m2, height_m, x, y (area centroid,
    LOCAL m), label (the planner code it took), reason.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    labels = np.asarray(face_labels, dtype=np.int64).copy()
    if labels.shape != (len(faces),):
        raise InputError(f"postprocess_labels: face_labels {labels.shape} must be ({len(faces)},)")
    n = len(faces)
    if n == 0:
        return labels.astype(np.int8)
    areas = face_areas(vertices, faces)
    pairs = face_adjacency_pairs(faces)
    fz = vertices[faces, 2]

    building = labels == BUILDING
    region = _regions(n, pairs, building[pairs[:, 0]] & building[pairs[:, 1]])
    k = int(region.max()) + 1
    r_area = np.bincount(region, weights=areas, minlength=k)
    zmax = np.full(k, -np.inf)
    zmin = np.full(k, np.inf)
    np.maximum.at(zmax, region[building], fz[building].max(axis=1))
    np.minimum.at(zmin, region[building], fz[building].min(axis=1))
    small = (r_area < params.min_building_area_m2) | (zmax - zmin < params.min_building_height_m)
    majority, has = _neighbour_majority(region, labels, areas, pairs, k)
    target = np.where(has, majority, GROUND)
    drop = building & small[region]
    labels[drop] = target[region[drop]]
    if relabelled is not None:
        centroid = vertices[faces].mean(axis=1)
        r_xy = np.stack([np.bincount(region, weights=areas * centroid[:, i], minlength=k) for i in range(2)], 1)
        r_faces = np.bincount(region, minlength=k)
        for r in np.unique(region[drop]):
            reason = (f"area {r_area[r]:.1f} m^2 < min_building_area_m2 = {params.min_building_area_m2:g}"
                      if r_area[r] < params.min_building_area_m2 else
                      f"height difference {zmax[r] - zmin[r]:.2f} m < min_building_height_m = "
                      f"{params.min_building_height_m:g}")
            xy = r_xy[r] / max(r_area[r], 1e-12)
            relabelled.append({"faces": int(r_faces[r]), "area_m2": float(r_area[r]),
                               "height_m": float(zmax[r] - zmin[r]), "x": float(xy[0]), "y": float(xy[1]),
                               "label": int(target[r]), "reason": reason})

    region = _regions(n, pairs, labels[pairs[:, 0]] == labels[pairs[:, 1]])
    k = int(region.max()) + 1
    r_area = np.bincount(region, weights=areas, minlength=k)
    majority, has = _neighbour_majority(region, labels, areas, pairs, k)
    tiny = (r_area < params.min_region_area_m2) & has
    move = tiny[region]
    labels[move] = majority[region[move]]
    return labels.astype(np.int8)


def label_metrics(pred: np.ndarray, gt: np.ndarray, face_areas: np.ndarray, ignore_unclassified: bool = True) -> dict:
    """Face-area-weighted evaluation of predicted labels (F,) against ground truth (F,), planner codes,
    face_areas (F,) m^2. As in SUM's evaluation, faces whose ground truth is unclassified are left out
    when ignore_unclassified.

    Returns {"accuracy", "mean_iou" (over classes present in ground truth or prediction),
    "evaluated_area_m2", "per_class": {name: {"precision", "recall", "iou", "gt_area_m2", "pred_area_m2"}}
    (None where a ratio is 0/0), "classes": names in code order, "confusion_m2": 5x5 nested list of
    areas, rows = ground truth code, columns = predicted code}.
    """
    pred = np.asarray(pred, dtype=np.int64)
    gt = np.asarray(gt, dtype=np.int64)
    w = np.asarray(face_areas, dtype=np.float64)
    if not pred.shape == gt.shape == w.shape:
        raise InputError(f"label_metrics: pred {pred.shape}, gt {gt.shape} and face_areas {w.shape} must match")
    for name, arr in (("pred", pred), ("gt", gt)):
        if arr.size and (arr.min() < 0 or arr.max() >= N_CLASSES):
            raise InputError(f"label_metrics: {name} holds codes outside 0..{N_CLASSES - 1}")
    keep = gt != UNCLASSIFIED if ignore_unclassified else np.ones(gt.shape, dtype=bool)
    conf = np.bincount(gt[keep] * N_CLASSES + pred[keep], weights=w[keep],
                       minlength=N_CLASSES * N_CLASSES).reshape(N_CLASSES, N_CLASSES)
    return metrics_from_confusion(conf)


def metrics_from_confusion(conf: np.ndarray) -> dict:
    """`label_metrics`' dictionary from a (5, 5) confusion matrix of areas, m^2 (rows = ground truth
    code, columns = predicted code)."""
    conf = np.asarray(conf, dtype=np.float64)
    total = conf.sum()

    def ratio(a, b):
        return float(a / b) if b > 0 else None

    per_class, ious = {}, []
    for code in range(N_CLASSES):
        tp = conf[code, code]
        gt_area, pred_area = conf[code].sum(), conf[:, code].sum()
        if gt_area == 0 and pred_area == 0:
            continue
        iou = ratio(tp, gt_area + pred_area - tp)
        ious.append(iou)
        per_class[CLASS_NAMES[code]] = {"precision": ratio(tp, pred_area), "recall": ratio(tp, gt_area), "iou": iou,
                                        "gt_area_m2": float(gt_area), "pred_area_m2": float(pred_area)}
    return {
        "accuracy": ratio(np.trace(conf), total),
        "mean_iou": float(np.mean(ious)) if ious else None,
        "evaluated_area_m2": float(total),
        "per_class": per_class,
        "classes": [CLASS_NAMES[c] for c in range(N_CLASSES)],
        "confusion_m2": conf.tolist(),
    }
