"""Shared route-test scene: views over a 100 m x 100 m site around one box, for the solver and graph tests."""

import numpy as np
import pandas as pd

from semplan_ops.safety.shell import DSMShell, ShellCollider


def box_site(n_points=40, n_strips=10, seed=0, obstacle=True, point_z=(22.0, 40.0), clear_of=None):
    """(views, collider): a 100 m x 100 m site on 1 m cells with a 20 m x 20 m box 15 m high in the middle
    (none when not obstacle); n_strips strips of 4 views 5 m apart at 22-35 m and n_points point views at
    heights drawn from point_z (m). With clear_of (m), only the points farther than that from the shell stay."""
    rng = np.random.default_rng(seed)
    elev = np.zeros((100, 100))
    if obstacle:
        elev[40:60, 40:60] = 15.0
    collider = ShellCollider(DSMShell(elevation=elev, cell_size=1.0, origin_xy=np.zeros(2), base_z=-1.0))
    start = rng.uniform(5, 80, (n_strips, 2))
    k = np.arange(4)
    strips = np.c_[(start[:, :1] + 5 * k).ravel(), np.repeat(start[:, 1], 4), np.repeat(rng.uniform(22, 35, n_strips), 4)]
    pts = np.c_[rng.uniform(0, 100, (n_points, 2)), rng.uniform(*point_z, n_points)]
    if clear_of is not None:
        pts = pts[collider.clearance(pts) > clear_of]
    xyz = np.vstack([strips, pts])
    views = pd.DataFrame({"view_id": np.arange(len(xyz)), "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
                          "pitch_deg": -45.0, "yaw_deg": 0.0,
                          "strip_id": np.r_[np.repeat(np.arange(n_strips), 4), np.full(len(pts), -1)],
                          "strip_order": np.r_[np.tile(k, n_strips), np.zeros(len(pts), dtype=int)]})
    return views, collider
