"""Evaluation samples: stratified area-proportional samples of a mesh and their classes. The evaluator
(`evaluate.evaluate_views`) scores coverage on them; the coverage closure closes holes on the same ones."""

from __future__ import annotations

import numpy as np

from semplan_ops.core.errors import InputError
from semplan_ops.core.geometry import face_cross
from semplan_ops.core.labels import CLASS_NAMES

#: Fixed seed of the evaluation samples (same samples for every plan on one mesh).
SAMPLE_SEED = 0


def surface_samples(vertices, faces, samples_per_m2: float = 1.0, seed: int = SAMPLE_SEED):
    """Stratified area-proportional samples of a triangle mesh.

    vertices (V, 3) m, faces (F, 3) int. Returns (points (S, 3), normals (S, 3) unit face normals,
    face (S,) int64 index of the sampled face); face f gets floor(A_f samples_per_m2 + u_f) samples.
    """
    if not samples_per_m2 > 0:
        raise InputError(f"samples_per_m2 = {samples_per_m2!r}: must be > 0 ([report] samples_per_m2)")
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    tri = vertices[faces]
    cross = face_cross(vertices, faces)
    area2 = np.linalg.norm(cross, axis=1)
    rng = np.random.default_rng(seed)
    count = np.floor(0.5 * area2 * samples_per_m2 + rng.random(len(faces))).astype(np.int64)
    count[area2 <= 1e-12] = 0
    face = np.repeat(np.arange(len(faces)), count)
    r1, r2 = rng.random(len(face)), rng.random(len(face))
    # Uniform in a triangle: sqrt on the first coordinate.
    s1 = np.sqrt(r1)
    w0, w1, w2 = 1.0 - s1, s1 * (1.0 - r2), s1 * r2
    t = tri[face]
    points = w0[:, None] * t[:, 0] + w1[:, None] * t[:, 1] + w2[:, None] * t[:, 2]
    normals = cross[face] / area2[face, None]
    return points, normals, face


def sample_classes(face_labels, face) -> np.ndarray:
    """Class name (S,) object of each evaluation sample: the `CLASS_NAMES` entry of its face's label
    (face_labels (F,) planner codes, face (S,) int face index of `surface_samples`), "unclassified" for
    unknown codes."""
    names = np.array([CLASS_NAMES.get(int(c), "unclassified") for c in range(max(CLASS_NAMES) + 1)], dtype=object)
    return names[np.clip(np.asarray(face_labels, dtype=np.int64)[face], 0, max(CLASS_NAMES))]
