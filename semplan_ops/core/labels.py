"""Semantic classes: SUM integer codes, names, colours and the paper's label folding.

Codes follow the SUM benchmark (Gao et al. 2021): 1 ground, 2 vegetation, 3 building, 4 water;
-1 and 0 are unclassified. SUM's vehicle (5) folds into ground and boat (6) into water, as §3.3.2 does.
"""

from __future__ import annotations

import numpy as np

UNCLASSIFIED = 0
GROUND = 1
VEGETATION = 2
BUILDING = 3
WATER = 4
SUM_VEHICLE = 5
SUM_BOAT = 6

#: The planner's classes, in code order.
CLASS_CODES: dict[str, int] = {
    "unclassified": UNCLASSIFIED,
    "ground": GROUND,
    "vegetation": VEGETATION,
    "building": BUILDING,
    "water": WATER,
}
CLASS_NAMES: dict[int, str] = {v: k for k, v in CLASS_CODES.items()}

#: Classes that get photographed (unclassified surfaces get no views of their own).
PHOTO_CLASSES: tuple[str, ...] = ("building", "ground", "vegetation", "water")

#: Display colours (RGB, 0-255) as in SUM's viewer: ground brown, vegetation green, building yellow, water blue.
CLASS_COLORS: dict[int, tuple[int, int, int]] = {
    UNCLASSIFIED: (0, 0, 0),
    GROUND: (170, 85, 0),
    VEGETATION: (0, 255, 0),
    BUILDING: (255, 255, 0),
    WATER: (0, 255, 255),
}


def fold_sum_labels(labels: np.ndarray) -> np.ndarray:
    """Map raw SUM labels (F,) int to planner codes (F,) int8: vehicle->ground, boat->water, -1->0.

    Raises ValueError naming the offending values when a label is outside SUM's range [-1, 6].
    """
    labels = np.asarray(labels).astype(np.int64)
    bad = (labels < -1) | (labels > SUM_BOAT)
    if bad.any():
        values = np.unique(labels[bad])[:10].tolist()
        raise ValueError(
            f"labels out of SUM range [-1, 6]: found {values} on {int(bad.sum())} faces; "
            "expected -1/0 unclassified, 1 ground, 2 vegetation, 3 building, 4 water, 5 vehicle, 6 boat"
        )
    out = labels.copy()
    out[out == -1] = UNCLASSIFIED
    out[out == SUM_VEHICLE] = GROUND
    out[out == SUM_BOAT] = WATER
    return out.astype(np.int8)


def class_colors(labels: np.ndarray) -> np.ndarray:
    """Per-face display colours (F, 3) uint8 for planner codes (F,)."""
    table = np.zeros((max(CLASS_COLORS) + 1, 3), dtype=np.uint8)
    for code, rgb in CLASS_COLORS.items():
        table[code] = rgb
    labels = np.asarray(labels, dtype=np.int64)
    return table[np.clip(labels, 0, len(table) - 1)]
