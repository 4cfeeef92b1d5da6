"""Typed parameter groups, one per `site.toml` section, with the paper's defaults and validation.

Every group is a frozen dataclass. Fields carry their bounds in `metadata`; `__post_init__` checks
types and bounds and raises `ParameterError` with the section, the key, the value and what is allowed.
`PlanParams.from_toml(path)` reads a whole `site.toml`; unknown sections or keys are rejected (a typo
must not silently fall back to a default). `values_fingerprint(group.to_dict())` hashes the effective values
(defaults filled in), so writing a default explicitly does not change a data version.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from semplan_ops.core.labels import PHOTO_CLASSES
from semplan_ops.core.errors import ParameterError


def _p(default, lo=None, hi=None, *, lo_open=False, hi_open=False, choices=None, doc=""):
    """A parameter field with bounds (lo/hi inclusive unless *_open) or a set of choices."""
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "choices": choices, "doc": doc}
    if isinstance(default, (list, dict)):
        raise TypeError("use tuples for sequence defaults")
    return field(default=default, metadata=meta)


def _type_ok(value, default) -> bool:
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, float):
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, int):
        return isinstance(value, int) and not isinstance(value, bool)
    if isinstance(default, str):
        return isinstance(value, str)
    if isinstance(default, tuple):
        return isinstance(value, (tuple, list))
    return True


@dataclass(frozen=True)
class ParamGroup:
    """Base class: validation and TOML mapping for one section."""

    section: ClassVar[str] = ""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            default = f.default
            where = f"[{self.section}] {f.name} = {value!r}"
            if value is None or default is None and value is None:
                continue
            if default is not None and default is not dataclasses.MISSING and not _type_ok(value, default):
                raise ParameterError(f"{where}: expected {type(default).__name__}")
            if isinstance(default, float) and isinstance(value, int):
                object.__setattr__(self, f.name, float(value))
                value = float(value)
            if isinstance(value, list):
                object.__setattr__(self, f.name, tuple(value))
                value = tuple(value)
            m = f.metadata
            if not m:
                continue
            if m.get("choices") is not None and value not in m["choices"]:
                raise ParameterError(f"{where}: must be one of {list(m['choices'])}")
            values = value if isinstance(value, tuple) else (value,)
            for v in values:
                if not isinstance(v, (int, float)) or isinstance(v, bool):
                    continue
                if isinstance(v, float) and not math.isfinite(v):
                    raise ParameterError(f"{where}: must be a finite number")
                lo, hi = m.get("lo"), m.get("hi")
                if lo is not None and (v <= lo if m["lo_open"] else v < lo):
                    raise ParameterError(f"{where}: must be {'>' if m['lo_open'] else '>='} {lo}{_doc(m)}")
                if hi is not None and (v >= hi if m["hi_open"] else v > hi):
                    raise ParameterError(f"{where}: must be {'<' if m['hi_open'] else '<='} {hi}{_doc(m)}")
        self.check()

    def check(self) -> None:
        """Cross-field checks; override in groups that need them."""

    @classmethod
    def from_mapping(cls, data: dict[str, Any] | None):
        """Build from a TOML table; unknown keys raise ParameterError with a close match."""
        data = dict(data or {})
        names = [f.name for f in dataclasses.fields(cls)]
        for key in data:
            if key not in names:
                close = [n for n in names if n.startswith(key)] or difflib.get_close_matches(key, names, n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else f"; known keys: {', '.join(names)}"
                raise ParameterError(f"[{cls.section}] unknown key '{key}'{hint}")
        return cls(**data)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _jsonable(getattr(self, f.name)) for f in dataclasses.fields(self)}



def values_fingerprint(values: dict) -> str:
    """The one parameter hash: sha256 (hex, 16 chars) of JSON-able values with sorted keys, e.g. a group's
    `to_dict()` (the data version of a parameter source)."""
    return hashlib.sha256(json.dumps(values, sort_keys=True).encode()).hexdigest()[:16]


def _doc(m) -> str:
    return f" ({m['doc']})" if m.get("doc") else ""


def _jsonable(v):
    if isinstance(v, tuple):
        return [_jsonable(x) for x in v]
    return v


@dataclass(frozen=True)
class SiteParams(ParamGroup):
    """`[site]`: name and geo-reference. Either origin_lat/lon/alt (mesh in local ENU metres) or `crs`
    (mesh in that projected CRS, e.g. "EPSG:3067"). `takeoff` is the home point (x, y[, z]) in the mesh
    frame; empty = the lowest ground point nearest the site centre."""

    section: ClassVar[str] = "site"
    name: str = ""
    origin_lat: float | None = None
    origin_lon: float | None = None
    origin_alt: float | None = None
    crs: str = ""
    takeoff: tuple = ()

    def check(self):
        if self.origin_lat is not None and not -90 <= self.origin_lat <= 90:
            raise ParameterError(f"[site] origin_lat = {self.origin_lat}: must be within [-90, 90] degrees")
        if self.origin_lon is not None and not -180 <= self.origin_lon <= 180:
            raise ParameterError(f"[site] origin_lon = {self.origin_lon}: must be within [-180, 180] degrees")
        if len(self.takeoff) not in (0, 2, 3):
            raise ParameterError(f"[site] takeoff = {list(self.takeoff)}: give [x, y] or [x, y, z] in the mesh frame")

    @property
    def has_georef(self) -> bool:
        return bool(self.crs) or (self.origin_lat is not None and self.origin_lon is not None)


@dataclass(frozen=True)
class MeshParams(ParamGroup):
    """`[mesh]`: plausibility limits for the proxy mesh: extent (metres) and size (triangles)."""

    section: ClassVar[str] = "mesh"
    min_extent_m: float = _p(1.0, 0.0, lo_open=True, doc="smaller extents suggest kilometres or degrees")
    max_extent_m: float = _p(20000.0, 0.0, lo_open=True, doc="larger extents suggest millimetres")
    min_faces: int = _p(20, 1, doc="fewer triangles cannot hold ground and one building (walls + roof) to plan")

    def check(self):
        if self.min_extent_m >= self.max_extent_m:
            raise ParameterError(f"[mesh] min_extent_m = {self.min_extent_m}: must be < max_extent_m = {self.max_extent_m}")


@dataclass(frozen=True)
class SegmentationParams(ParamGroup):
    """`[segmentation]`: §3.3.1 region growing. tau_d metres, tau_theta degrees, tau_color L1 on RGB in [0, 1]."""

    section: ClassVar[str] = "segmentation"
    tau_d: float = _p(0.5, 0.0, lo_open=True, doc="distance of the free vertex to the region plane, m")
    tau_theta_deg: float = _p(90.0, 0.0, 180.0, lo_open=True, doc="normal angle to the region plane, degrees")
    tau_color: float = _p(30.0 / 255.0, 0.0, 3.0, lo_open=True, doc="L1 colour distance, RGB in [0, 1]")
    seed_planarity_quantile: float = _p(1.0, 0.0, 1.0, lo_open=True, doc="fraction of most planar vertices used as seeds")
    refit_every: int = _p(1, 1, doc="refit the region plane after this many accepted faces")


@dataclass(frozen=True)
class FeatureParams(ParamGroup):
    """`[features]`: §3.3.2 feature extraction (SUM RF features)."""

    section: ClassVar[str] = "features"
    multiscale_radii_m: tuple = _p((10.0, 20.0, 40.0), 0.0, lo_open=True, doc="neighbourhood radii, m")
    ground_radius_m: float = _p(20.0, 0.0, lo_open=True, doc="radius for the local ground level, m")
    hue_bins: int = _p(15, 1)


#: Site styles of the synthetic generator (one module each in semplan_ops/synthetic/styles/).
SYNTH_STYLES: tuple[str, ...] = ("suburb", "courtyard", "street", "campus", "riverside", "harbour")


@dataclass(frozen=True)
class ModelParams(ParamGroup):
    """Training of the (not partitioned) semantic model: SUM-RF settings of §3.3.2."""

    section: ClassVar[str] = "model"
    n_estimators: int = _p(200, 1)
    max_depth: int = _p(50, 1)
    class_weight: str = _p("balanced", choices=("balanced", "balanced_subsample", "none"))
    max_samples: float = _p(0.25, 0.0, 1.0, lo_open=True, doc="fraction of the segments each tree's bootstrap draws (1 = all)")
    training_dir: str = ""
    training_seeds: tuple = _p(tuple(range(9101, 9113)), 0, doc="one synthetic tile per seed")
    training_styles: tuple = _p(SYNTH_STYLES, doc="site styles of the synthetic tiles, cycled over the seeds")
    randomise: bool = True  # domain-randomised synthetic tiles (palettes, shading, resolution, noise, slope)
    heldout_seed: int = _p(9199, 0, doc="held-out tiles: one per style, seeds heldout_seed, heldout_seed + 1, ...")
    random_state: int = _p(0, 0)

    def check(self):
        unknown = [s for s in self.training_styles if s not in SYNTH_STYLES]
        if unknown or not self.training_styles:
            raise ParameterError(f"[model] training_styles = {list(self.training_styles)}: give one or more of "
                                 f"{list(SYNTH_STYLES)}")
        held = set(range(self.heldout_seed, self.heldout_seed + len(self.training_styles)))
        if held & set(self.training_seeds):
            raise ParameterError(f"[model] training_seeds {sorted(held & set(self.training_seeds))} are held-out "
                                 f"seeds (heldout_seed = {self.heldout_seed} + style index); choose others")


@dataclass(frozen=True)
class ClassificationParams(ParamGroup):
    """`[classification]`: post-processing of the RF prediction (§3.3.2)."""

    section: ClassVar[str] = "classification"
    min_building_area_m2: float = _p(15.0, 0.0, doc="connected building regions smaller than this are relabelled")
    min_building_height_m: float = _p(2.0, 0.0, doc="building regions with less height difference are relabelled")
    min_region_area_m2: float = _p(2.0, 0.0, doc="isolated regions smaller than this take their neighbours' label")


@dataclass(frozen=True)
class TargetParams(ParamGroup):
    """`[targets]`: §3.4.1 Polyfit building models, alpha-shape outlines, target decomposition."""

    section: ClassVar[str] = "targets"
    building_min_area_m2: float = _p(15.0, 0.0)
    building_min_height_m: float = _p(2.0, 0.0)
    sample_spacing_m: float = _p(0.5, 0.0, lo_open=True, doc="point-cloud sampling of building regions")
    ransac_distance_m: float = _p(0.3, 0.0, lo_open=True)
    ransac_min_points: int = _p(40, 3)
    merge_angle_deg: float = _p(10.0, 0.0, 90.0, doc="theta_t")
    merge_support_fraction: float = _p(0.2, 0.0, 1.0, doc="N_t as a fraction of the smaller support set")
    lambda_fitting: float = _p(0.43, 0.0)
    lambda_complexity: float = _p(0.30, 0.0)
    lambda_coverage: float = _p(0.27, 0.0)
    max_candidate_faces: int = _p(3000, 10, doc="larger arrangements drop their smallest planes")
    ransac_normal_deg: float = _p(30.0, 0.0, 90.0, lo_open=True, doc="RANSAC inliers' normals within this of the plane")
    # Beyond the paper (reproducible models): the branch and bound stops after a node count, which gives
    # the same model on every machine and load; the time limit is only a safety net (its machine-dependent
    # incumbent is discarded and the building falls back to its 2.5D model).
    milp_node_limit: int = _p(5000, 1, doc="HiGHS branch-and-bound nodes per building (deterministic stop)")
    milp_time_limit_s: float = _p(600.0, 0.0, lo_open=True, doc="HiGHS safety time limit per building, s")
    alpha_m: float = _p(1.5, 0.0, lo_open=True, doc="alpha-shape circumradius limit, m")
    simplify_tolerance_m: float = _p(0.5, 0.0, doc="Douglas-Peucker tolerance, m")
    point_target_max_area_m2: float = _p(1.0, 0.0, doc="smaller non-building polygons become point targets")
    # Beyond the paper: at 3x the building distance one vegetation image covers ~3,200 m^2, so canopy
    # patches below this area are photographed far more cheaply as point targets (the submodular
    # selection lets one view serve many crowns) than with a flight strip each. Measured on the demo:
    # 486 -> 63 vegetation images, vegetation coverage 0.98 -> 0.91.
    vegetation_point_target_max_area_m2: float = _p(200.0, 0.0, doc="vegetation polygons below this -> point targets")
    # The paper adds every non-building polygon boundary as a line target; our surface strips already
    # image each edge from two strips (lines swept +-s/2 beyond the outline), so the boundary strips were
    # measured to add 43 % more terrain images for +0.1 points of ground coverage. Off by default.
    terrain_line_targets: bool = False
    # Photo regions (outlines.merge_photo_regions): adjacent same-class plane segments merge while the
    # region stays one plane. Flatness bounds the photography-distance spread: +-1 m at the ground's
    # 30 m is +-3 % GSD, +-3 m at vegetation's 45 m +-7 % (canopies are rough anyway), +-0.5 m at
    # water's 45 m ~1 % (water is flat; tight so regions do not climb the banks). 0 m or 0 deg = no merging.
    ground_merge_angle_deg: float = _p(15.0, 0.0, 90.0, doc="max angle of a merged ground segment to the region plane")
    vegetation_merge_angle_deg: float = _p(35.0, 0.0, 90.0, doc="same for vegetation (canopies curve)")
    water_merge_angle_deg: float = _p(10.0, 0.0, 90.0, doc="same for water")
    ground_flatness_m: float = _p(1.0, 0.0, doc="max |distance| of a ground region's faces to its plane, m")
    vegetation_flatness_m: float = _p(3.0, 0.0, doc="same for vegetation, m")
    water_flatness_m: float = _p(0.5, 0.0, doc="same for water, m")
    # Beyond the paper (no building left behind): a Polyfit model whose 90th-percentile distance to its
    # region's samples exceeds this is poor (e.g. a courtyard block closed into a solid box); the 2.5D
    # fallback replaces it when that fits better.
    fallback_max_distance_m: float = _p(1.0, 0.0, lo_open=True, doc="poor Polyfit model beyond this p90 distance, m")


@dataclass(frozen=True)
class CameraParams(ParamGroup):
    """`[camera]`: default DJI Mavic 3E wide camera."""

    section: ClassVar[str] = "camera"
    width_px: int = _p(5280, 1)
    height_px: int = _p(3956, 1)
    pixel_size_m: float = _p(3.3e-6, 0.0, lo_open=True)
    focal_length_m: float = _p(12.0e-3, 0.0, lo_open=True)
    gimbal_pitch_min_deg: float = _p(-90.0, -180.0, 0.0)
    gimbal_pitch_max_deg: float = _p(35.0, 0.0, 180.0)
    # Capture on the move (strips with a fixed gimbal, distance-triggered): the strip speed is bounded by
    # motion blur, speed x exposure <= 1/2 GSD, and by the shortest interval between two shots.
    exposure_s: float = _p(1.0 / 1000.0, 0.0, 1.0, lo_open=True, doc="shutter time of a survey photo, s")
    min_shot_interval_s: float = _p(0.7, 0.0, 60.0, lo_open=True,
                                    doc="shortest interval between two photos, s (Mavic 3E ~0.7 s)")


@dataclass(frozen=True)
class ViewpointParams(ParamGroup):
    """`[viewpoints]`: §3.4.2 multi-resolution strips. distance_m sets the building GSD; each other class
    flies at multiplier x distance and multiplier x GSD."""

    section: ClassVar[str] = "viewpoints"
    distance_m: float = _p(15.0, 0.0, lo_open=True, doc="building photography distance d, m")
    building_multiplier: float = _p(1.0, 0.0, lo_open=True)
    ground_multiplier: float = _p(2.0, 0.0, lo_open=True)
    vegetation_multiplier: float = _p(3.0, 0.0, lo_open=True)
    water_multiplier: float = _p(3.0, 0.0, lo_open=True)
    forward_overlap: float = _p(0.65, 0.0, 0.95, hi_open=True, doc="h_overlap, along a strip")
    side_overlap: float = _p(0.50, 0.0, 0.95, hi_open=True, doc="w_overlap, between strips")
    h_threshold: float = _p(1.3, 0.0, lo_open=True, doc="reconstructability H_T")
    d_max_factor: float = _p(2.0, 1.0, doc="d_max = factor x class distance")
    classes: tuple = _p(PHOTO_CLASSES, doc="classes that get views")
    nadir_tolerance_deg: float = _p(5.0, 0.0, 30.0, doc="surfaces this close to horizontal fly nadir, strip direction free")
    point_tilt_deg: float = _p(20.0, 0.0, 60.0, doc="tilt of 4 extra point-target candidates; 0 = Eq. (6) view only")
    # Beyond the paper (issue 16): point targets and coverage holes first get candidates halfway between two
    # photos of a terrain sweep that passes within reach (viewpoints.strip_gaps), flown without a detour;
    # the Eq. (6) candidates then close what those leave. Measured on six bench_energy sites: the same
    # point-target deficit E_H on five, lower on street, with 36-74 views on the sweeps instead of 34-55 stops.
    gap_candidates: int = _p(12, 0, doc="candidates per target at sweep gaps; 0 = Eq. (6) candidates only")
    ray_offset_m: float = _p(0.3, 0.0, doc="visibility rays start this far off the target plane (proxy-mesh noise)")
    # Beyond the paper (issue 16): the nadir-photographed terrain of these classes is flown as a few
    # boustrophedon sweeps (viewpoints.sweeps) instead of one set of strips per polygon.
    sweep_classes: tuple = _p(("ground", "vegetation", "water"), doc="classes flown as terrain sweeps")
    sweep_max_slope_deg: float = _p(30.0, 0.0, 60.0, doc="steeper surface targets keep their own strips")
    sweep_band_m: float = _p(8.0, 0.0, lo_open=True, doc="adjacent polygons whose heights differ more are separate sweeps, m")
    # Canopy matching needs more overlap (forest mapping flies >= 80 % forward); flown on the move, forward
    # overlap costs images, not path. Measured on the demo: vegetation coverage 0.915 -> 0.937 with 11
    # fewer scattered point-target stops, +11 images.
    vegetation_sweep_forward_overlap: float = _p(0.80, 0.0, 0.95, hi_open=True,
                                                 doc="forward overlap of the vegetation sweeps")
    # Beyond the paper (issue 16): after the safety and sky-view steps, building strips (then strip end
    # views) whose removal costs no site-surface sample with H >= H_T any H (up to prune_h_factor x H_T,
    # at every class's range) are dropped before the coverage closure (strips.prune_redundant_strips).
    # Measured on the campus site (seed 31): 915 -> 849 images, evaluator coverage building 0.985 -> 0.984,
    # vegetation 0.911 -> 0.910.
    prune_redundant_strips: bool = True
    prune_h_factor: float = _p(1.0, 1.0, doc="pruning keeps each sample's H (when >= H_T) up to this x H_T")

    def check(self):
        for key in ("classes", "sweep_classes"):
            unknown = [c for c in getattr(self, key) if c not in PHOTO_CLASSES]
            if unknown:
                raise ParameterError(f"[viewpoints] {key} = {list(getattr(self, key))}: unknown class {unknown[0]!r}; "
                                     f"known: {list(PHOTO_CLASSES)}")
        if "building" in self.sweep_classes:
            raise ParameterError("[viewpoints] sweep_classes: 'building' cannot be swept (facades need their own "
                                 "strips); use ground, vegetation, water")

    @staticmethod
    def class_keys(cls: str) -> tuple[str, ...]:
        """The keys only class `cls`'s views depend on (its per-class data version): (f"{cls}_multiplier",),
        plus vegetation_sweep_forward_overlap for vegetation."""
        if cls not in PHOTO_CLASSES:
            raise ParameterError(f"[viewpoints] unknown class {cls!r}; known: {list(PHOTO_CLASSES)}")
        return (f"{cls}_multiplier",) + (("vegetation_sweep_forward_overlap",) if cls == "vegetation" else ())

    def multiplier(self, cls: str) -> float:
        if cls not in PHOTO_CLASSES:
            raise ParameterError(f"[viewpoints] unknown class {cls!r}; known: {list(PHOTO_CLASSES)}")
        return getattr(self, f"{cls}_multiplier")

    def sweep_forward_overlap(self, cls: str) -> float:
        """Forward overlap of a class's sweeps (viewpoints.sweeps)."""
        return self.vegetation_sweep_forward_overlap if cls == "vegetation" else self.forward_overlap

    def class_distance(self, cls: str) -> float:
        """Photography distance (m) of a class."""
        return self.distance_m * self.multiplier(cls)


@dataclass(frozen=True)
class SafetyParams(ParamGroup):
    """`[safety]`: §3.5.1 DSM safety shell and viewpoint adjustment."""

    section: ClassVar[str] = "safety"
    d_safe: float = _p(5.0, 0.0, lo_open=True, doc="avoidance distance, m (box side 2 d_safe)")
    cell_size_m: float = _p(1.0, 0.1, 5.0, doc="DSM grid interval, m")
    max_rotation_deg: float = _p(60.0, 0.0, 90.0, lo_open=True)
    rotation_step_deg: float = _p(2.0, 0.0, 30.0, lo_open=True)
    # Beyond the paper: before a view is dropped, the rotation sweep is retried at these fractions of its
    # distance (finer GSD), which saves the facades of courtyards and narrow streets; () = paper's rule.
    closer_distance_factors: tuple = _p((0.75, 0.5), 0.0, 1.0, lo_open=True, hi_open=True)


@dataclass(frozen=True)
class SkyViewParams(ParamGroup):
    """`[skyview]`: §3.5.2 RTK sky-view check on low building views."""

    section: ClassVar[str] = "skyview"
    resolution_px: int = _p(256, 16, 4096)
    min_ratio: float = _p(0.5, 0.0, 1.0)
    raise_step_m: float = _p(2.0, 0.0, lo_open=True)
    max_view_angle_deg: float = _p(60.0, 0.0, 90.0, lo_open=True)
    height_fraction: float = _p(0.5, 0.0, 1.0, doc="check views lower than this fraction of their building")


@dataclass(frozen=True)
class RouteParams(ParamGroup):
    """`[route]`: §3.6 energy model, solver and sorties. SI units (kg, m/s, kg/m^3, m^2, Wh, s)."""

    section: ClassVar[str] = "route"
    mass_kg: float = _p(0.915, 0.0, lo_open=True, doc="Mavic 3E take-off mass")
    speed_m_s: float = _p(5.0, 0.0, lo_open=True)
    air_density: float = _p(1.225, 0.0, lo_open=True)
    rotor_area_m2: float = _p(0.1791, 0.0, lo_open=True, doc="4 x pi x (0.1194 m)^2, 9.4-inch (0.2388 m) props")
    drag_coefficient: float = _p(1.0, 0.0, lo_open=True)
    frontal_area_m2: float = _p(0.0283, 0.0, lo_open=True)
    battery_wh: float = _p(77.0, 0.0, lo_open=True)
    hover_endurance_min: float = _p(45.0, 0.0, lo_open=True)
    usable_battery_fraction: float = _p(0.8, 0.0, 1.0, lo_open=True)
    calibrate_hover: bool = True
    climb_work: bool = True
    photo_stop_s: float = _p(2.0, 0.0, doc="hover per photo taken at a stop (not on the move), s")
    # Beyond the paper (issue 16): charged by the solvers (not the energy) on each leg between two classes
    # of views (the buildings, each terrain class), so the tour finishes a class and changes altitude band
    # rarely. Not between two buildings: charging those made the tour loop each building of a street over
    # its roofs instead of flying the facing facades along the street (street site 16.9 vs 14.4 km).
    # ~20 J is one metre of flight at the survey speed.
    cluster_switch_j: float = _p(400.0, 0.0, doc="solver charge per switch between classes, J")
    solver: str = _p("aco", choices=("aco", "lkh"))
    aco_iterations: int = _p(500, 1)
    aco_ants: int = _p(20, 1)
    aco_stall_iterations: int = _p(50, 1)
    aco_alpha: float = _p(1.0, 0.0)
    aco_beta: float = _p(3.0, 0.0)
    aco_evaporation: float = _p(0.1, 0.0, 1.0, lo_open=True)
    candidate_list_size: int = _p(15, 2)
    # Beyond the paper (issue 18, big sites): above this many graph nodes the energy graph keeps only each
    # node's graph_neighbours nearest legs (plus strip and home legs) and costs any other leg on demand, so
    # memory grows ~linearly with the views instead of with their square (a dense graph holds ~8 n x n
    # float arrays while it is built and solved: ~400 MB at 2,500 nodes). The sparse solver is slower per
    # node (~6x on 1,540 nodes), so graphs of this size and below stay dense.
    dense_graph_max_nodes: int = _p(2500, 3, doc="largest energy graph whose every leg is costed (n x n)")
    graph_neighbours: int = _p(24, 2, doc="legs costed exactly per node of a larger (sparse) energy graph")
    seed: int = _p(0, 0)

    @property
    def usable_battery_j(self) -> float:
        """The one definition of the usable battery: usable_battery_fraction x battery_wh x 3600 J per sortie."""
        return self.usable_battery_fraction * self.battery_wh * 3600.0


@dataclass(frozen=True)
class MissionParams(ParamGroup):
    """`[mission]`: exported flight files (`semplan_ops.mission`)."""

    section: ClassVar[str] = "mission"
    #: The keys the route's energy model reads (the hold at strip ends): their own parameter source, so
    #: a change of the rest of [mission] re-writes the files without re-routing.
    energy_keys: ClassVar[tuple[str, ...]] = ("settle_s",)
    autopilot: str = _p("ardupilot", choices=("ardupilot", "px4"),
                        doc="MAVLink files' firmware; sets the default item budget and the .plan firmwareType")
    max_mission_items: int = _p(0, 0, doc="mission items per MAVLink file (home item included); 0 = the "
                                          "autopilot's budget (ArduPilot 700, PX4 500); longer sorties are "
                                          "split into <stem>_part<p> files")
    geofence: bool = True
    fence_margin_m: float = _p(10.0, 5.0, doc="every waypoint lies at least this far inside the .plan inclusion "
                                              "fence, m")
    fence_polygon: tuple = _p((), doc="your inclusion fence [[lat, lon], ...] (WGS84 degrees, >= 3 corners); "
                                      "empty = a fence built around the route")
    settle_s: float = _p(1.0, 0.0, doc="hover after arriving at a photo stop before the shot (gimbal and "
                                       "airframe settle), s; part of [route] photo_stop_s")
    drone_enum: int = _p(77, 0, doc="DJI WPML droneEnumValue (77 = Mavic 3E/3T)")
    drone_sub_enum: int = _p(0, 0)
    payload_enum: int = _p(66, 0, doc="DJI WPML payloadEnumValue (66 = M3E camera)")

    def check(self):
        if not self.fence_polygon:
            return
        where = f"[mission] fence_polygon = {list(map(list, self.fence_polygon))[:4]}"
        try:
            ring = tuple((float(lat), float(lon)) for lat, lon in self.fence_polygon)
        except (TypeError, ValueError):
            raise ParameterError(f"{where}: give [[lat, lon], ...] pairs of numbers (WGS84 degrees)") from None
        if len(ring) < 3:
            raise ParameterError(f"{where}: a fence needs >= 3 corners")
        if not all(math.isfinite(a) and math.isfinite(b) and -90 <= a <= 90 and -180 <= b <= 180 for a, b in ring):
            raise ParameterError(f"{where}: latitudes must be within [-90, 90], longitudes within [-180, 180] degrees")
        object.__setattr__(self, "fence_polygon", ring)


@dataclass(frozen=True)
class ReportParams(ParamGroup):
    """`[report]`: evaluation, baselines and asset-check thresholds."""

    section: ClassVar[str] = "report"
    #: keys of the evaluation samples: a source of their own, so the coverage closure that closes holes on
    #: the same samples does not re-run on the other [report] keys
    sample_keys: ClassVar[tuple[str, ...]] = ("samples_per_m2",)
    building_coverage_min: float = _p(0.95, 0.0, 1.0)
    samples_per_m2: float = _p(1.0, 0.0, lo_open=True)
    oblique_altitude_m: float = _p(50.0, 0.0, lo_open=True)
    oblique_tilt_deg: float = _p(45.0, 0.0, 90.0)
    # The geometry-only baseline: what a photogrammetrist sets for a reconstruction flight (issue 16).
    geometric_forward_overlap: float = _p(0.80, 0.0, 0.95, hi_open=True, doc="geometry-only baseline, along strips")
    geometric_side_overlap: float = _p(0.70, 0.0, 0.95, hi_open=True, doc="geometry-only baseline, between strips")
    baselines: bool = True


@dataclass(frozen=True)
class ClosureParams(ParamGroup):
    """`[closure]`: coverage closure after the sky-view step (beyond the paper; issue 14). The final safe
    views are scored on area samples of every class's surface targets; samples with H < H_T are holes,
    clustered into patches, and views around each patch's normal are added greedily (coverage gain per
    cost) until each class's target is met or no safe candidate helps. Targets are fractions of the
    target area with H >= H_T, per building for the building class, per class otherwise; 0 = no closure."""

    section: ClassVar[str] = "closure"
    building_target: float = _p(0.97, 0.0, 1.0, doc="per building")
    # ground holes are mostly wall feet and yard corners seen by too few views at 30 m; measured on the
    # demo and generated sites (ground 0.87-0.89 after safety), closing them to 0.90 took 23-54 views
    # for < 1 point: the default only repairs large losses
    ground_target: float = _p(0.85, 0.0, 1.0)
    vegetation_target: float = _p(0.0, 0.0, 1.0, doc="canopies are rough; off by default")
    water_target: float = _p(0.0, 0.0, 1.0, doc="water does not reconstruct; off by default")
    # the report scores building coverage on the mesh's building faces, not on the targets (a model face
    # inside the proxy, a wall foot the model cuts off): closure closes those samples too (issue 16: the
    # plan's building coverage at or above the geometry-only baseline's, ~0.99 on the demo, 0.9935 on the
    # harbour site of bench_energy, which 0.99 left 0.002 under; 0.995 costs 1-40 images a site there)
    mesh_building_target: float = _p(0.995, 0.0, 1.0, doc="site-wide, on the evaluator's samples of the building-labelled mesh faces")
    # most of a canopy's surface is crown sides (|nz| < 0.3), which the nadir sweeps see at grazing angles;
    # the vegetation targets are the nadir polygons only, so the closure closes the evaluator's samples of the
    # vegetation-labelled faces with oblique views (issue 16: vegetation coverage within 3 points of the
    # geometry-only baseline's, 0.967-0.977). Measured on the demo and the campus / courtyard / riverside
    # sites of bench_energy, closure alone: 0.96 adds 18 / 17 / 34 / 22 views for vegetation 0.915 / 0.911 /
    # 0.854 / 0.888 -> 0.960-0.962; 0.97 adds 23 / 21 / 44 / 31 views for 0.970-0.973
    mesh_vegetation_target: float = _p(0.96, 0.0, 1.0, doc="site-wide, on the evaluator's samples of the vegetation-labelled mesh faces")
    samples_per_m2: float = _p(0.5, 0.0, lo_open=True, doc="grid density of the building target samples; other classes / multiplier^2")
    patch_link_m: float = _p(3.0, 0.0, lo_open=True, doc="holes closer than this (and facing alike) form one patch, m")
    patch_size_factor: float = _p(0.5, 0.0, lo_open=True, doc="patches are cut into cells of this x class distance")
    distance_factors: tuple = _p((1.0, 0.75, 0.5), 0.0, 1.0, lo_open=True, doc="candidate distances / class distance")
    tilt_steps_deg: tuple = _p((-15.0, 0.0, 15.0, 30.0, 45.0, 60.0, 75.0), -90.0, 90.0, doc="elevation offsets from the patch normal")
    turn_steps_deg: tuple = _p((-60.0, -30.0, 0.0, 30.0, 60.0), -90.0, 90.0, doc="azimuth offsets from the patch normal")
    reach_factor: float = _p(1.6, 0.0, 2.0, lo_open=True, doc="along each candidate direction the nearest safe pose up to this x class distance is a candidate too (over the eaves of a canyon)")
    image_cost_m: float = _p(10.0, 0.0, doc="one added image costs as much as flying this far, m (2 s stop at 5 m/s)")
    min_patch_area_m2: float = _p(1.0, 0.0, doc="smaller hole patches are not reported as open")
    min_gain_m2: float = _p(1.0, 0.0, doc="an added view must cut the deficit sum A_s (exp(H_T - H) - 1)+ by this, m^2")

    def target(self, cls: str) -> float:
        """Coverage target of a class (fraction of its target area with H >= H_T)."""
        if cls not in PHOTO_CLASSES:
            raise ParameterError(f"[closure] unknown class {cls!r}; known: {list(PHOTO_CLASSES)}")
        return getattr(self, f"{cls}_target")

    def mesh_target(self, cls: str) -> float:
        """Site-wide coverage target of a class on the evaluator's samples of its mesh faces (0 for classes
        without a mesh_<class>_target: not scored on the mesh)."""
        if cls not in PHOTO_CLASSES:
            raise ParameterError(f"[closure] unknown class {cls!r}; known: {list(PHOTO_CLASSES)}")
        return getattr(self, f"mesh_{cls}_target", 0.0)


@dataclass(frozen=True)
class ChecksParams(ParamGroup):
    """`[checks]`: which plan checks veto the mission. Safety checks (clearance, legs, battery) always do;
    a coverage shortfall after closure is a warning unless require_coverage."""

    section: ClassVar[str] = "checks"
    require_coverage: bool = False


@dataclass(frozen=True)
class SynthParams(ParamGroup):
    """`[synth]`: synthetic proxy-mesh generator (`semplan_ops.synthetic.generator`); not part of a site's plan.
    Lengths in metres; colour noise is the RMS length of the per-face RGB offset (RGB in [0, 1]).
    n_buildings, include_tower, n_water, n_roads and building_gap_m lay out the "suburb" style; the other
    styles place their own building set, water body and streets (see their modules) and use the rest."""

    section: ClassVar[str] = "synth"
    size_m: float = _p(200.0, 40.0, 2000.0, doc="side of the square site, m")
    n_buildings: int = _p(6, 0, 200)
    include_tower: bool = True
    n_trees: int = _p(40, 0, 5000)
    n_water: int = _p(1, 0, 20)
    n_roads: int = _p(2, 0, 20)
    n_cars: int = _p(6, 0, 500)
    edge_m: float = _p(1.0, 0.3, 3.0, doc="target triangle edge length, m")
    noise_m: float = _p(0.03, 0.0, 0.5, doc="vertex noise standard deviation, m")
    color_noise: float = _p(0.04, 0.0, 0.5)
    terrain_amplitude_m: float = _p(2.0, 0.0, 20.0, doc="height range of the gentle terrain, m")
    building_gap_m: float = _p(15.0, 0.0, 100.0, doc="clearance between buildings and to the site border, m")
    style: str = _p("suburb", choices=SYNTH_STYLES, doc="site layout (semplan_ops.synthetic.styles)")
    randomise: bool = False  # domain randomisation: palette, shading, resolution, noise, slope, tree shapes
    terrain_rise_m: float = _p(20.0, 0.0, 200.0, doc="riverside style: terrain rise across the site, m")
    utm_offsets: bool = False  # write the mesh in UTM (crs = EPSG:326zz) instead of local ENU metres


GROUPS: tuple[type[ParamGroup], ...] = (
    SiteParams, MeshParams, SegmentationParams, FeatureParams, ClassificationParams, TargetParams,
    CameraParams, ViewpointParams, SafetyParams, SkyViewParams, RouteParams, MissionParams, ReportParams,
    ClosureParams, ChecksParams,
)
SECTIONS: dict[str, type[ParamGroup]] = {g.section: g for g in GROUPS}


@dataclass(frozen=True)
class PlanParams:
    """All per-site parameter groups of one `site.toml`."""

    site: SiteParams = field(default_factory=SiteParams)
    mesh: MeshParams = field(default_factory=MeshParams)
    segmentation: SegmentationParams = field(default_factory=SegmentationParams)
    features: FeatureParams = field(default_factory=FeatureParams)
    classification: ClassificationParams = field(default_factory=ClassificationParams)
    targets: TargetParams = field(default_factory=TargetParams)
    camera: CameraParams = field(default_factory=CameraParams)
    viewpoints: ViewpointParams = field(default_factory=ViewpointParams)
    safety: SafetyParams = field(default_factory=SafetyParams)
    skyview: SkyViewParams = field(default_factory=SkyViewParams)
    route: RouteParams = field(default_factory=RouteParams)
    mission: MissionParams = field(default_factory=MissionParams)
    report: ReportParams = field(default_factory=ReportParams)
    closure: ClosureParams = field(default_factory=ClosureParams)
    checks: ChecksParams = field(default_factory=ChecksParams)

    @classmethod
    def from_mapping(cls, data: dict[str, Any]) -> "PlanParams":
        for name in data:
            if name not in SECTIONS:
                close = difflib.get_close_matches(name, list(SECTIONS), n=1)
                hint = f" (did you mean [{close[0]}]?)" if close else f"; known sections: {', '.join(SECTIONS)}"
                raise ParameterError(f"unknown section [{name}]{hint}")
            if not isinstance(data[name], dict):
                raise ParameterError(f"[{name}] must be a table of keys, got {data[name]!r}")
        return cls(**{name: SECTIONS[name].from_mapping(data.get(name)) for name in SECTIONS})

    @classmethod
    def from_toml(cls, path: str | Path) -> "PlanParams":
        path = Path(path)
        if not path.exists():
            return cls()
        try:
            data = tomllib.loads(path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ParameterError(f"{path}: not valid TOML: {exc}") from exc
        try:
            return cls.from_mapping(data)
        except ParameterError as exc:
            raise ParameterError(f"{path}: {exc}") from exc

    def group(self, section: str) -> ParamGroup:
        return getattr(self, section)
