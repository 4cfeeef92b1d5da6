"""Lightweight polygonal building models by Polyfit (Nan & Wonka 2017), §3.4.1 of the paper.

One building region at a time: connected building faces of the proxy mesh (`regions`) ->
area-proportional point cloud (plus the ground plane that closes the 2.5D proxy from below) -> RANSAC
planes with the paper's merging, completed by vertical footprint planes where a facade is missing
(`planes`) -> candidate faces from the arrangement of all planes inside the enlarged bounding box
(`arrangement`) -> data fitting / model complexity / point coverage terms and the binary program with
the "0 or 2 faces per edge" constraints solved exactly by HiGHS (`selection`) -> a closed,
outward-oriented polygonal surface (`assembly`); one building and all buildings in `model`.

All coordinates are LOCAL metres (x east, y north, z up). Planes are stored as n . p + d = 0 with unit n.
"""

from semplan_ops.targets.polyfit.arrangement import Candidates, candidate_faces
from semplan_ops.targets.polyfit.assembly import model_edges_closed, model_mesh
from semplan_ops.evaluation.completeness import building_summary, buildings_line
from semplan_ops.targets.polyfit.fallback import MODEL_KINDS
from semplan_ops.targets.polyfit.model import COLUMNS, choose_model, reconstruct_building, reconstruct_buildings
from semplan_ops.targets.polyfit.planes import Planes, detect_planes, footprint_walls, merge_planes
from semplan_ops.targets.polyfit.regions import (building_regions, face_adjacency, region_base_heights,
                                                 sample_region)
from semplan_ops.targets.polyfit.selection import face_terms, select_faces

__all__ = ["COLUMNS", "MODEL_KINDS", "Candidates", "Planes", "building_regions", "building_summary", "buildings_line", "choose_model", "candidate_faces", "detect_planes",
           "face_adjacency", "face_terms", "footprint_walls", "merge_planes", "model_edges_closed",
           "model_mesh", "reconstruct_building", "reconstruct_buildings", "region_base_heights",
           "sample_region", "select_faces"]
