"""Benchmark of mesh reading: which PLY parser core/mesh_io.py uses, and what load_mesh costs.

A 500k-face binary PLY (double x, y, z; uchar-int vertex lists, uchar rgb, int label) is read, as the
median of `--runs` runs,
  - by trimesh's PLY parser (trimesh.exchange.ply.load_ply; mesh_io's reader for such files),
  - by plyfile (PlyData.read, materialised), when plyfile is installed,
  - by mesh_io's own numba record scan (_read_binary_ply_lists, used only when list lengths vary),
and the same for a 500k-polygon binary PLY of mixed triangles and quads (which trimesh cannot read),
then load_mesh end to end (parse, validation, fan triangulation, colours) on the triangle file.
Measured 2026-12-15 (2 shared cores, plyfile 1.1.5 installed for the comparison only): triangles
trimesh 0.016-0.043 s, our scan 0.8-2.1 s, plyfile 6.4 s (its lists are read record by record; its lazy
memmap path needs fixed list lengths declared up front); mixed lists: ours 1.4-1.7 s, plyfile 5.7 s ->
mesh_io keeps trimesh for uniform lists and its own scan for varying ones; plyfile is not a dependency.
load_mesh end to end on the triangle file: 1.0 s.

Run: .venv/bin/python bench/bench_mesh_io.py [--runs 3] [--faces 500000]
"""

from __future__ import annotations

import argparse
import tempfile
import warnings
from pathlib import Path

import numpy as np
from trimesh.exchange.ply import load_ply

from benchlib import timed
from semplan_ops.core.mesh_io import _ply_header, _read_binary_ply_lists, _triangle_ply_bytes, load_mesh


def _mixed_ply(path: Path, vertices: np.ndarray, n_faces: int, rng) -> None:
    """Binary PLY of n_faces polygons, each a triangle or a quad at random, with rgb."""
    k = rng.choice([3, 4], n_faces)
    idx = rng.integers(0, len(vertices), (n_faces, 4)).astype("<i4")
    sizes = np.where(k == 3, 1 + 12 + 3, 1 + 16 + 3)
    off = np.concatenate([[0], np.cumsum(sizes)])
    body = np.zeros(off[-1], np.uint8)
    for kk in (3, 4):
        sel = np.flatnonzero(k == kk)
        rec = np.zeros(len(sel), [("n", "u1"), ("i", "<i4", (kk,)), ("c", "u1", (3,))])
        rec["n"], rec["i"], rec["c"] = kk, idx[sel, :kk], 120
        b = np.frombuffer(rec.tobytes(), np.uint8).reshape(len(sel), -1)
        body[off[sel][:, None] + np.arange(b.shape[1])] = b
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(vertices)}\nproperty double x\n"
            f"property double y\nproperty double z\nelement face {n_faces}\nproperty list uchar int vertex_indices\n"
            "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    path.write_bytes(head.encode() + vertices.astype("<f8").tobytes() + body.tobytes())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--faces", type=int, default=500_000)
    args = ap.parse_args()
    try:
        import plyfile
    except ImportError:
        plyfile = None
    rng = np.random.default_rng(0)
    n_v = args.faces // 2 + 10_000
    vertices = rng.random((n_v, 3)) * 100.0
    faces = rng.integers(0, n_v, (args.faces, 3))
    with tempfile.TemporaryDirectory() as tmp:
        tri = Path(tmp) / "tri.ply"
        tri.write_bytes(_triangle_ply_bytes(vertices, faces, rng.integers(0, 255, (args.faces, 3)).astype(np.uint8),
                                            np.ones(args.faces, int)))
        mixed = Path(tmp) / "mixed.ply"
        _mixed_ply(mixed, vertices, args.faces, rng)
        for name, path in (("triangles", tri), ("mixed triangles/quads", mixed)):
            blob = path.read_bytes()
            row = [f"{name} ({args.faces:,} faces, {len(blob) / 1e6:.0f} MB):"]
            if name == "triangles":
                t, _ = timed(lambda: load_ply(open(path, "rb"), skip_materials=True, fix_texture=False), args.runs)
                row.append(f"trimesh {t:.3f} s")
            t, _ = timed(lambda: _read_binary_ply_lists(path, blob, _ply_header(path, blob)), args.runs)
            row.append(f"mesh_io numba scan {t:.3f} s")
            if plyfile is not None:
                def read_all():
                    data = plyfile.PlyData.read(str(path))
                    return [np.asarray(data[e.name].data) for e in data.elements]
                t, _ = timed(read_all, 1)
                row.append(f"plyfile {t:.3f} s (1 run)")
            else:
                row.append("plyfile not installed")
            print(" | ".join(row))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t, mesh = timed(lambda: load_mesh(tri), args.runs)
        print(f"load_mesh end to end on the triangle file: {t:.3f} s for {len(mesh.faces):,} kept faces "
              f"(median of {args.runs}; colours: {mesh.colour_source})")


if __name__ == "__main__":
    main()
