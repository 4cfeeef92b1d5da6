"""Views on the sweeps' own lines (issue 16): candidates at a sweep's gaps, the cut of the strip there,
and a route that flies the stop between the pieces without a detour."""

import numpy as np
import pandas as pd
import pytest

from semplan_ops.core.params import CameraParams, RouteParams
from semplan_ops.route.aco import solve_route
from semplan_ops.route.energy import EnergyModel, build_energy_graph
from semplan_ops.route.sorties import plan_sorties, route_table
from semplan_ops.safety.shell import DSMShell, ShellCollider
from semplan_ops.viewpoints.camera import direction_from_pitch_yaw
from semplan_ops.viewpoints.columns import ON_STRIP_COLUMN
from semplan_ops.viewpoints.strip_gaps import MIN_COS, REACH_FACTOR, cut_strips_at_stops, gap_candidates, strip_gaps


def _sweep(n=10, spacing=10.0, z=30.0, strip_id=4, cls="ground"):
    """One nadir sweep strip along x at height z, photos `spacing` m apart, flown on the move."""
    x = 10.0 + spacing * np.arange(n)
    return pd.DataFrame({"view_id": np.arange(n), "x": x, "y": 50.0, "z": z, "pitch_deg": -90.0, "yaw_deg": 90.0,
                         "class": cls, "kind": "surface", "strip_id": strip_id, "strip_order": np.arange(n),
                         "building_id": -1, "capture": "distance", "target_x": x, "target_y": 50.0, "target_z": 0.0})


def _stop(view_id, xyz, cls="vegetation"):
    return pd.DataFrame({"view_id": [view_id], "x": [xyz[0]], "y": [xyz[1]], "z": [xyz[2]], "pitch_deg": [-60.0],
                         "yaw_deg": [0.0], "class": [cls], "kind": ["point"], "strip_id": [-1], "strip_order": [-1],
                         "building_id": [-1], "capture": ["stop"], "target_x": [xyz[0]], "target_y": [xyz[1] + 10.0],
                         "target_z": [10.0]})


def test_strip_gaps_are_the_midpoints_of_consecutive_photos_of_moving_strips_only():
    views = pd.concat([_sweep(4), _sweep(3, strip_id=5, cls="building").assign(view_id=[10, 11, 12], y=80.0),
                       _stop(20, (0, 0, 30))], ignore_index=True)
    views.loc[views["strip_id"] == 5, "capture"] = "stop"  # a strip not flown on the move has no gaps
    gaps = strip_gaps(views, ["ground", "building"])
    assert gaps["positions"] == pytest.approx(np.array([[15.0, 50, 30], [25, 50, 30], [35, 50, 30]]))
    assert gaps["strip_id"].tolist() == [4, 4, 4] and gaps["order"].tolist() == [0, 1, 2]
    assert len(strip_gaps(views, ["vegetation"])["positions"]) == 0


def test_gap_candidates_aim_at_their_target_best_first_within_reach():
    gaps = strip_gaps(_sweep(10), ["ground"])["positions"]  # x = 15 .. 95 at y = 50, z = 30
    # a crown side at (50, 40, 10) facing +y (towards the sweep) and one facing -y (away from it)
    aim = np.array([[50.0, 40, 10], [50.0, 40, 10]])
    normals = np.array([[0.0, 1, 0], [0.0, -1, 0]])
    c = gap_candidates(aim, normals, distance_m=40.0 / REACH_FACTOR, d_max=90.0, gaps=gaps, per_target=3)
    assert set(c["target"].tolist()) == {0}  # the far side sees none at cos(theta) >= MIN_COS
    assert len(c["target"]) == 3
    # best first: the gaps nearest above the target (45 and 55 m along x), then the next one
    assert sorted(c["positions"][:2, 0].tolist()) == [45.0, 55.0] and c["positions"][2, 0] in (35.0, 65.0)
    rel = aim[0] - c["positions"]
    assert c["distance_m"] == pytest.approx(np.linalg.norm(rel, axis=1))
    looking = direction_from_pitch_yaw(c["pitch_deg"], c["yaw_deg"])
    assert looking == pytest.approx(rel / np.linalg.norm(rel, axis=1, keepdims=True), abs=1e-9)
    assert np.all((-rel / c["distance_m"][:, None]) @ normals[0] >= MIN_COS)
    # out of reach or no candidates asked: none
    assert len(gap_candidates(aim, normals, 15.0 / REACH_FACTOR, 90.0, gaps, 3)["target"]) == 0
    assert len(gap_candidates(aim, normals, 40.0 / REACH_FACTOR, 90.0, gaps, 0)["target"]) == 0


def test_a_stop_at_a_gap_cuts_its_strip_there_and_names_the_piece_before_it():
    views = pd.concat([_sweep(7), _stop(10, (35.0, 50, 30)), _stop(11, (35.1, 50, 30)), _stop(12, (55.0, 50.6, 30.3)),
                       _stop(13, (62.0, 58, 30)), _stop(14, (75.0, 50, 30))], ignore_index=True)
    out = cut_strips_at_stops(views)
    assert out.attrs["n_cuts"] == 2 and out.attrs["n_cut_strips"] == 1 and out.attrs["n_stops_on_strips"] == 3
    strip = out[out["view_id"] < 7]
    # photos at x = 10, 20, 30 | 40, 50 | 60, 70 (the stop at 55 moved 0.7 m off the line still cuts it; 8 m
    # off at 62, 58 and past the end at 75: no cut)
    assert strip["strip_id"].tolist() == [4, 4, 4, 5, 5, 6, 6]
    assert strip["strip_order"].tolist() == [0, 1, 2, 0, 1, 0, 1]
    assert (strip["capture"] == "distance").all()
    assert out.set_index("view_id")[ON_STRIP_COLUMN].loc[[10, 11, 12, 13, 14]].tolist() == [4, 4, 5, -1, -1]
    # a stop at the gap before the last photo leaves that photo alone: a stop
    views = pd.concat([_sweep(4), _stop(10, (35.0, 50, 30))], ignore_index=True)
    out = cut_strips_at_stops(views)
    assert out["capture"].tolist()[:4] == ["distance", "distance", "distance", "stop"]
    assert out["strip_id"].tolist()[:4] == [4, 4, 4, 5]
    # a photo the safety step dropped leaves a longer gap: a stop anywhere along it is on the line
    views = pd.concat([_sweep(6).drop(index=3), _stop(10, (43.0, 50.1, 30))], ignore_index=True)
    out = cut_strips_at_stops(views)
    assert out["strip_id"].tolist()[:5] == [4, 4, 4, 5, 5] and out[ON_STRIP_COLUMN].tolist()[-1] == 4
    # no stop on a line: the table is the same plus an all -1 column
    plain = cut_strips_at_stops(_sweep(4))
    assert plain.drop(columns=[ON_STRIP_COLUMN]).equals(_sweep(4)) and (plain[ON_STRIP_COLUMN] == -1).all()


def test_a_stop_on_a_sweeps_line_is_flown_between_its_pieces_without_a_detour():
    collider = ShellCollider(DSMShell(elevation=np.zeros((120, 120)), cell_size=1.0, origin_xy=np.zeros(2),
                                      base_z=-1.0))
    model = EnergyModel.from_params(RouteParams())
    cam = CameraParams()
    home = [5.0, 50.0, 0.0]
    sweep = pd.concat([_sweep(10), _sweep(10, strip_id=6).assign(view_id=np.arange(20, 30), y=72.0)],
                      ignore_index=True)
    with_stop = cut_strips_at_stops(pd.concat([sweep, _stop(40, (55.0, 50, 30))], ignore_index=True))
    graphs = [build_energy_graph(v, collider, 5.0, model, home, cam) for v in (sweep, with_stop)]
    tables = [route_table(g, plan_sorties(g, solve_route(g)), model) for g in graphs]
    legs = [np.linalg.norm(np.diff(t[["x", "y", "z"]].to_numpy(), axis=0), axis=1).sum() for t in tables]
    assert legs[1] == pytest.approx(legs[0], abs=1e-6)
    order = tables[1]["view_id"].tolist()
    at = order.index(40)
    assert {order[at - 1], order[at + 1]} == {4, 5}  # between the photos at x = 50 and 60
    # the stop is in the sweep's flight-order group: no class switch on either side
    g = graphs[1]
    stop_node = int(np.flatnonzero(g.node_view_ids == 40)[0])
    assert g.node_cluster[stop_node] == g.node_cluster[int(np.flatnonzero(g.node_view_ids == 4)[0])]
