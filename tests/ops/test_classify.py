"""Random-forest classification, model files, post-processing and metrics (§3.3.2)."""

import dataclasses
import pickle

import numpy as np
import pandas as pd
import pytest

from semplan_ops.segmentation.classify import (TILE_HEIGHT_FEATURE, build_training_set, evaluate_tile, label_metrics, load_model,
    postprocess_labels, predict_face_labels, save_model, segment_labels_from_faces, synthetic_tile,
    train_semantic_model, training_meshes, training_tile_params)
from semplan_ops.segmentation.features import FEATURE_COLUMNS
from semplan_ops.core.labels import BUILDING, GROUND, VEGETATION, WATER
from semplan_ops.core.params import ClassificationParams, ModelParams
from semplan_ops.core.errors import InputError

# Tiles for the held-out test: seeds used by neither the demo (1) nor the model defaults (9101..9112, 9199..).
# One small tile per style: a forest of two tiles (suburb, courtyard) ranged from accuracy 0.83 to 0.98 on the
# held-out tile with the forest's random_state alone; one per style gives >= 0.999 for every random_state tried.
TRAIN_SEEDS = (4201, 4202, 4203, 4204, 4205, 4206)
HELDOUT_SEED = 4299
SMALL_SITE = training_tile_params(120.0)


def grid(nx, ny, sx, sy, z=0.0, x0=0.0, y0=0.0):
    """Flat triangulated rectangle at height z: (V, 3), (F, 3); faces 2i and 2i+1... cover cell i."""
    u, v = np.meshgrid(np.linspace(x0, x0 + sx, nx + 1), np.linspace(y0, y0 + sy, ny + 1), indexing="ij")
    pts = np.column_stack([u.ravel(), v.ravel(), np.full(u.size, z)])
    idx = np.arange(u.size).reshape(nx + 1, ny + 1)
    p, q, r, s = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return pts, np.concatenate([np.column_stack([p, q, r]), np.column_stack([p, r, s])])


def cell_faces(nx, ny, i, j):
    """Both triangles of grid cell (i, j) from `grid`."""
    c = i * ny + j
    return [c, nx * ny + c]


def test_segment_labels_area_majority():
    face_segment = np.array([0, 0, 0, 1, 1, 2])
    labels = np.array([GROUND, BUILDING, BUILDING, VEGETATION, WATER, GROUND])
    areas = np.array([5.0, 1.0, 1.0, 1.0, 3.0, 1.0])  # segment 0: ground 5 m^2 beats building 2 m^2
    np.testing.assert_array_equal(segment_labels_from_faces(face_segment, labels, areas), [GROUND, WATER, GROUND])
    with pytest.raises(InputError, match="fold SUM labels"):
        segment_labels_from_faces(face_segment, labels + 3, areas)


def test_label_metrics_hand_case():
    gt = np.array([1, 1, 3, 3, 2, 0])
    pred = np.array([1, 3, 3, 3, 1, 2])
    areas = np.array([4.0, 1.0, 2.0, 2.0, 1.0, 10.0])  # the unclassified face is left out
    m = label_metrics(pred, gt, areas)
    assert m["evaluated_area_m2"] == 10.0
    assert m["accuracy"] == pytest.approx(8.0 / 10.0)
    b = m["per_class"]["building"]
    assert b["precision"] == pytest.approx(4 / 5) and b["recall"] == 1.0 and b["iou"] == pytest.approx(4 / 5)
    g = m["per_class"]["ground"]
    assert g["precision"] == pytest.approx(4 / 5) and g["recall"] == pytest.approx(4 / 5)
    assert g["iou"] == pytest.approx(4 / 6)
    v = m["per_class"]["vegetation"]
    assert v["recall"] == 0.0 and v["precision"] is None and v["iou"] == 0.0
    assert "water" not in m["per_class"]
    assert m["confusion_m2"][1] == [0.0, 4.0, 0.0, 1.0, 0.0]
    assert m["mean_iou"] == pytest.approx((4 / 6 + 0.0 + 4 / 5) / 3)
    assert label_metrics(pred, gt, areas, ignore_unclassified=False)["accuracy"] == pytest.approx(8.0 / 20.0)


def test_postprocess_small_and_flat_buildings_and_tiny_regions():
    nx = ny = 20  # 1 m cells, 2 faces each
    v, f = grid(nx, ny, 20.0, 20.0)
    labels = np.full(len(f), GROUND)
    # A 3 x 3 m "building" blob (9 m^2 < 15 m^2) raised 5 m: relabelled to its neighbours' label.
    blob = [k for i in range(2, 5) for j in range(2, 5) for k in cell_faces(nx, ny, i, j)]
    # A 6 x 6 m building region (36 m^2) that is flat (0 m height difference): relabelled.
    flat = [k for i in range(10, 16) for j in range(2, 8) for k in cell_faces(nx, ny, i, j)]
    # A 6 x 6 m building region with 5 m relief: kept.
    tall = [k for i in range(10, 16) for j in range(10, 16) for k in cell_faces(nx, ny, i, j)]
    # One 1 m^2 vegetation cell inside vegetation-free ground (< 2 m^2): becomes ground.
    speck = cell_faces(nx, ny, 4, 15)
    labels[blob + flat + tall] = BUILDING
    labels[speck] = VEGETATION
    tall_vertices = np.unique(f[tall])
    v[tall_vertices[: len(tall_vertices) // 2], 2] = 5.0
    v[np.unique(f[blob]), 2] = 5.0
    relabelled = []
    out = postprocess_labels(v, f, labels, ClassificationParams(), relabelled)
    assert out.dtype == np.int8
    # nothing dropped silently: both relabelled building regions are listed with area, place and reason
    by_area = sorted(relabelled, key=lambda r: r["area_m2"])
    assert [(round(r["area_m2"]), r["faces"], r["label"]) for r in by_area] == [(9, 18, GROUND), (36, 72, GROUND)]
    assert by_area[0]["reason"].startswith("area 9.0 m^2") and by_area[1]["reason"].startswith("height difference 0.00 m")
    assert (by_area[0]["x"], by_area[0]["y"]) == pytest.approx((3.5, 3.5)) and by_area[1]["height_m"] == 0.0
    assert (out[blob] == GROUND).all() and (out[flat] == GROUND).all()
    assert (out[tall] == BUILDING).all()
    assert (out[speck] == GROUND).all()
    assert (out == GROUND).sum() == len(f) - len(tall)
    # Thresholds at zero keep everything.
    keep = postprocess_labels(v, f, labels, ClassificationParams(0.0, 0.0, 0.0))
    np.testing.assert_array_equal(keep, labels)


def test_postprocess_isolated_building_falls_back_to_ground():
    v, f = grid(2, 2, 2.0, 2.0)
    out = postprocess_labels(v, f, np.full(len(f), BUILDING))
    assert (out == GROUND).all()


def _tiny_model(n_features=len(FEATURE_COLUMNS)):
    rng = np.random.default_rng(0)
    X = pd.DataFrame(rng.normal(size=(60, n_features)), columns=FEATURE_COLUMNS[:n_features])
    y = np.where(X["relative_elevation"] > 0, BUILDING, GROUND)
    return X, y, train_semantic_model(X, y, None, ModelParams(n_estimators=5))


def test_skops_round_trip(tmp_path):
    X, y, model = _tiny_model()
    path = tmp_path / "model.skops"
    save_model(model, path)
    loaded = load_model(path)
    assert "mean_height" in X.columns and list(loaded.feature_names_in_) == [c for c in X.columns if c != "mean_height"]
    np.testing.assert_array_equal(loaded.predict_proba(X[loaded.feature_names_in_]),
                                  model.predict_proba(X[model.feature_names_in_]))
    table = X.assign(segment_id=np.arange(len(X)))
    face_segment = np.array([0, 0, 1, 59])
    face_labels, seg_labels, proba = predict_face_labels(loaded, table, face_segment)
    assert proba.shape == (60, 5) and np.allclose(proba.sum(axis=1), 1.0)
    assert (proba[:, [0, 2, 4]] == 0).all()
    np.testing.assert_array_equal(seg_labels, model.predict(X[model.feature_names_in_]))
    np.testing.assert_array_equal(face_labels, seg_labels[face_segment])
    assert face_labels.dtype == np.int8


def test_model_file_errors(tmp_path):
    not_zip = tmp_path / "model.skops"
    not_zip.write_text("not a model")
    with pytest.raises(InputError, match="not a skops file"):
        load_model(not_zip)
    _, _, model = _tiny_model()
    pickled = tmp_path / "model.pkl"
    pickled.write_bytes(pickle.dumps(model))
    with pytest.raises(InputError, match="not a skops file"):
        load_model(pickled)
    with pytest.raises(InputError, match="does not exist"):
        load_model(tmp_path / "missing.skops")


def test_prediction_needs_the_models_columns():
    X, _, model = _tiny_model()
    with pytest.raises(InputError, match="re-train"):
        predict_face_labels(model, X.drop(columns="area").assign(segment_id=np.arange(len(X))), np.zeros(3, int))


def test_training_folder_errors(tmp_path):
    no_synth = dict(training_seeds=())
    with pytest.raises(InputError, match="does not exist"):
        training_meshes(ModelParams(training_dir=str(tmp_path / "nowhere"), **no_synth))
    with pytest.raises(InputError, match="no labelled"):
        training_meshes(ModelParams(training_dir=str(tmp_path), **no_synth))
    unlabelled = tmp_path / "unlabelled"
    unlabelled.mkdir()
    (unlabelled / "tile.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty double x\nproperty double y\nproperty double z\n"
        "element face 1\nproperty list uchar int vertex_indices\nproperty uchar red\nproperty uchar green\n"
        "property uchar blue\nend_header\n0 0 0\n10 0 0\n0 10 1\n3 0 1 2 90 90 90\n")
    with pytest.raises(InputError, match="no labelled"):
        training_meshes(ModelParams(training_dir=str(unlabelled), **no_synth))
    with pytest.raises(InputError, match="no training tiles"):
        training_meshes(ModelParams(**no_synth))
    bad = tmp_path / "bad_labels.ply"
    bad.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty double x\nproperty double y\n"
                   "property double z\nelement face 1\nproperty list uchar int vertex_indices\nproperty int label\n"
                   "property uchar red\nproperty uchar green\nproperty uchar blue\n"
                   "end_header\n0 0 0\n10 0 0\n0 10 1\n3 0 1 2 9 90 90 90\n")
    with pytest.warns(UserWarning, match="bad_labels.ply.*outside SUM's"), \
            pytest.raises(InputError, match="no labelled"):
        training_meshes(ModelParams(training_dir=str(tmp_path), **no_synth))


def test_sum_folder_tile_is_read_with_folded_labels(tmp_path):
    ply = tmp_path / "tile.ply"
    ply.write_text("ply\nformat ascii 1.0\nelement vertex 4\nproperty double x\nproperty double y\n"
                   "property double z\nelement face 2\nproperty list uchar int vertex_indices\nproperty int label\n"
                   "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
                   "7700 4700 10\n7710 4700 10\n7710 4710 10\n7700 4710 10\n3 0 1 2 5 90 90 90\n3 0 2 3 6 0 0 200\n")
    tiles = training_meshes(ModelParams(training_dir=str(tmp_path), training_seeds=()))
    assert [t.name for t in tiles] == ["tile.ply"]
    np.testing.assert_array_equal(tiles[0].face_labels, [GROUND, WATER])  # vehicle -> ground, boat -> water


@pytest.fixture(scope="module")
def heldout_run():
    """A 40-tree forest trained on six small synthetic tiles (one per style), evaluated on another."""
    train = training_meshes(ModelParams(training_seeds=TRAIN_SEEDS), SMALL_SITE)
    ts = build_training_set(train)
    model = train_semantic_model(ts.X, ts.y, ts.sample_weight, ModelParams(n_estimators=40))
    test = training_meshes(ModelParams(training_seeds=(HELDOUT_SEED,)), SMALL_SITE)[0]
    return ts, model, test


def test_training_set_one_sample_per_segment(heldout_run):
    ts, *_ = heldout_run
    assert list(ts.X.columns) == [c for c in FEATURE_COLUMNS if c != "mean_height"] + [TILE_HEIGHT_FEATURE]
    assert len(ts.X) == len(ts.y) == len(ts.sample_weight) == len(ts.tile)
    assert set(ts.tile) == {f"synthetic-{style}-{seed}" for style, seed in
                            zip(("suburb", "courtyard", "street", "campus", "riverside", "harbour"), TRAIN_SEEDS)}
    assert {GROUND, VEGETATION, BUILDING} <= set(np.unique(ts.y))
    np.testing.assert_allclose(ts.sample_weight, ts.X["area"])


def test_heldout_synthetic_accuracy(heldout_run):
    _, model, tile = heldout_run
    m = evaluate_tile(model, tile)
    # The acceptance levels are 0.92 / 0.88; this small 40-tree model reaches ~0.99 on this tile.
    assert m["accuracy"] >= 0.95
    assert m["per_class"]["building"]["iou"] >= 0.92
    assert m["raw_accuracy"] >= 0.9


def test_labels_do_not_depend_on_the_vertical_datum(heldout_run):
    """The harbour site in UTM (z + its 10 m altitude) had quays labelled building and three buildings
    merged into one region: the forest never sees the absolute height, so lifting a tile by 10 m or
    250 m leaves its labels as they are."""
    _, model, tile = heldout_run
    assert "mean_height" not in model.feature_names_in_ and TILE_HEIGHT_FEATURE in model.feature_names_in_
    base = evaluate_tile(model, tile)
    for dz in (10.0, 250.0):
        lifted = evaluate_tile(model, dataclasses.replace(tile, vertices=tile.vertices + [0.0, 0.0, dz]))
        assert lifted["accuracy"] == pytest.approx(base["accuracy"], abs=1e-3)
        assert lifted["per_class"]["building"]["iou"] == pytest.approx(base["per_class"]["building"]["iou"], abs=2e-3)


@pytest.fixture(scope="module")
def water_model():
    """A 40-tree forest trained on four domain-randomised 160 m tiles of the styles that hold water."""
    params = ModelParams(n_estimators=40, training_seeds=(4301, 4302, 4303, 4304),
                         training_styles=("riverside", "harbour", "suburb", "campus"))
    ts = build_training_set(training_meshes(params, WATER_SITE))
    return train_semantic_model(ts.X, ts.y, ts.sample_weight, params)


WATER_SITE = training_tile_params(160.0)


def test_a_synthetic_river_is_labelled_water(water_model):
    tile = synthetic_tile(4399, "riverside", True, WATER_SITE)
    assert (tile.face_labels == WATER).sum() > 1000
    m = evaluate_tile(water_model, tile)
    assert m["per_class"]["water"]["iou"] >= 0.8, m["per_class"]["water"]


def test_a_dark_pond_is_labelled_water(water_model):
    tile = synthetic_tile(4398, "suburb", False, WATER_SITE)
    water = tile.face_labels == WATER
    assert water.sum() > 100
    rng = np.random.default_rng(0)
    colours = tile.face_colors.copy()
    colours[water] = np.array([0.09, 0.11, 0.12]) + rng.normal(0.0, 0.01, (int(water.sum()), 3))
    dark = dataclasses.replace(tile, face_colors=np.clip(colours, 0.0, 1.0))
    m = evaluate_tile(water_model, dark)
    assert m["per_class"]["water"]["iou"] >= 0.8, m["per_class"]["water"]
