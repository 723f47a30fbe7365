"""Throughput benchmark of the object-geometry queries (``hoisynth bench geometry``).

The test object is a torus (major radius 6 cm, tube radius 2 cm, so about the size of a mug
handle or a donut) tessellated to about ``target_faces`` triangles: a torus has a hole, so the
inside/outside test cannot cheat with a convex-hull shortcut. Query points are uniform in the
mesh bounding box grown by 2 cm on each side, so about 15% of them are inside.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
import trimesh

from hoisynth.geometry.mesh import ObjectMesh, backend_name
from hoisynth.geometry.sdf_grid import SDFGrid

MAJOR_RADIUS_M = 0.06
MINOR_RADIUS_M = 0.02
QUERY_PADDING_M = 0.02


def benchmark_torus(target_faces: int = 5000) -> ObjectMesh:
    """A torus with about ``target_faces`` triangles (2 * major * minor, major = 2 * minor)."""
    minor = max(3, round(math.sqrt(target_faces / 4.0)))
    major = max(3, round(target_faces / (2.0 * minor)))
    tm = trimesh.creation.torus(
        MAJOR_RADIUS_M, MINOR_RADIUS_M, major_sections=major, minor_sections=minor
    )
    return ObjectMesh.from_trimesh(tm, name=f"torus{len(tm.faces)}")


def _timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def run_geometry_benchmark(
    num_points: int = 1_000_000, target_faces: int = 5000, seed: int = 0
) -> list[dict[str, Any]]:
    """Time distance queries on a ~``target_faces`` torus with ``num_points`` random queries.

    Returns:
        One row per operation with keys ``operation``, ``points`` (number of queries),
        ``seconds`` (wall time), ``queries_per_s`` (None for the one-off tree build), ``faces``
        and ``backend``.
    """
    mesh = benchmark_torus(target_faces)
    rng = np.random.default_rng(seed)
    lo, hi = mesh.bounds[0] - QUERY_PADDING_M, mesh.bounds[1] + QUERY_PADDING_M
    q = rng.uniform(lo, hi, size=(num_points, 3))
    q_torch = torch.from_numpy(q.astype(np.float32))
    backend = backend_name()
    rows: list[dict[str, Any]] = []

    def add(operation: str, n: int, seconds: float, backend_used: str, rate: bool = True) -> None:
        rows.append(
            {
                "operation": operation,
                "points": n,
                "seconds": seconds,
                "queries_per_s": n / max(seconds, 1e-12) if rate else None,
                "faces": len(mesh.faces),
                "backend": backend_used,
            }
        )

    # The first query builds the AABB tree and winding-number hierarchy; time it separately.
    sec, _ = _timed(lambda: mesh.unsigned_distance(q[:1]))
    add("build query trees (+1 query)", 1, sec, backend, rate=False)
    sec, _ = _timed(lambda: mesh.unsigned_distance(q))
    add("unsigned distance", num_points, sec, backend)
    sec, _ = _timed(lambda: mesh.signed_distance(q))
    add("signed distance", num_points, sec, backend)
    sec, _ = _timed(lambda: mesh.contains(q))
    add("contains", num_points, sec, backend)
    sec, grid = _timed(lambda: SDFGrid.from_mesh(mesh, resolution=64, cache_dir=None))
    add(f"SDF grid build {'x'.join(map(str, grid.shape))}", grid.values.numel(), sec, backend)
    with torch.no_grad():
        grid.query(q_torch[:16])  # warm-up: torch's first-call dispatch/allocation overhead
        sec, _ = _timed(lambda: grid.query(q_torch))
    add("SDF grid lookup (torch f32)", num_points, sec, "torch")
    q_grad = q_torch.clone().requires_grad_(True)
    sec, _ = _timed(lambda: grid.query(q_grad).sum().backward())
    add("SDF grid lookup + backward", num_points, sec, "torch")
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    """Plain-text table of :func:`run_geometry_benchmark` rows."""
    header = f"{'operation':<32} {'points':>10} {'seconds':>9} {'queries/s':>12}  backend"
    lines = [header, "-" * len(header)]
    for r in rows:
        rate = "-" if r["queries_per_s"] is None else f"{r['queries_per_s']:.3g}"
        lines.append(
            f"{r['operation']:<32} {r['points']:>10d} {r['seconds']:>9.3f} "
            f"{rate:>12}  {r['backend']}"
        )
    if rows:
        lines.append(
            f"mesh: torus with {rows[0]['faces']} faces; torch threads: {torch.get_num_threads()}"
        )
    return "\n".join(lines)
