"""Reading and writing 2D g2o files.

Supported lines (whitespace-separated; blank lines and lines starting with ``#`` are skipped)::

    VERTEX_SE2 id x y theta
    EDGE_SE2 i j dx dy dtheta I11 I12 I13 I22 I23 I33     upper triangle of the information (x, y, theta)
    EDGE_PLACE_XY i j zx zy I11 I12 I22                    slam_gym extension: position-only edge
    FIX id                                                 accepted only for the first vertex

``EDGE_PLACE_XY`` stores the virtual place sensor's revisit (paper eq. 13-15): world-frame
``p_j - p_i`` measured as ``(zx, zy)`` with 2x2 information. g2o itself has no such edge; the tag is
written only for graphs that hold position edges.

``FIX``: every optimiser here fixes the gauge on the first pose (lowest id), so ``FIX`` naming that
vertex is accepted as a no-op and any other ``FIX`` is rejected with a ValueError, since honouring it
would silently change the gauge. Any other tag (``VERTEX_XY``, ``EDGE_SE2_XY``, 3D types ...) is
rejected with a ValueError naming it.

Vertices are ordered by id. A file with edges but no ``VERTEX_SE2`` lines gets the odometry-chained
initial estimate (:func:`slam_gym.posegraph.graph.chained_poses`, first pose at the origin). Corrupt
input raises ValueError naming the file and the line.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from slam_gym.atomic_file import write_atomically

from .graph import PoseGraph, chained_poses, not_positive_definite

_TOKENS = {"VERTEX_SE2": 5, "EDGE_SE2": 12, "EDGE_PLACE_XY": 8, "FIX": None}


_ID_RANGE = (-(2**63), 2**63 - 1)  # ids are stored as int64


def _parse_int(token: str, where: str) -> int:
    try:
        value = int(token)
    except ValueError:
        raise ValueError(f"{where}: vertex id {token[:40]!r} is not an integer") from None
    if not _ID_RANGE[0] <= value <= _ID_RANGE[1]:
        raise ValueError(f"{where}: vertex id {token[:40]} is outside the 64-bit range [-2^63, 2^63 - 1]")
    return value


def _parse_floats(tokens: list[str], where: str) -> list[float]:
    try:
        values = [float(t) for t in tokens]
    except ValueError as err:
        raise ValueError(f"{where}: non-numeric value ({err})") from None
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{where}: non-finite value")
    return values


def _upper_to_matrix(u: list[float], dim: int) -> np.ndarray:
    m = np.zeros((dim, dim))
    m[np.triu_indices(dim)] = u
    return m + np.triu(m, 1).T


# A g2o line holds a tag and at most a dozen numbers; one longer than this is no g2o line, and is
# refused having read no more of it.
MAX_LINE_BYTES = 1 << 16


def read_g2o(path: str | os.PathLike) -> PoseGraph:
    """Read a 2D g2o file into a :class:`PoseGraph` (see the module docstring for the format)."""
    path = Path(path)
    vertices: dict[int, tuple[list[float], int]] = {}
    edges: list[tuple[int, int, list[float], np.ndarray, int]] = []
    places: list[tuple[int, int, list[float], np.ndarray, int]] = []
    fixed: list[tuple[int, int]] = []
    with open(path, "rb") as f:
        for lineno, raw in enumerate(iter(lambda: f.readline(MAX_LINE_BYTES + 1), b""), start=1):
            if len(raw) > MAX_LINE_BYTES:
                raise ValueError(f"{path}:{lineno}: a line of more than {MAX_LINE_BYTES} bytes (a g2o line is a tag "
                                 "and a dozen numbers)")
            skipped = 3 if lineno == 1 and raw.startswith(b"\xef\xbb\xbf") else 0  # a byte-order mark is not a tag
            try:
                line = raw[skipped:].decode("utf-8")
            except UnicodeDecodeError as err:
                raise ValueError(f"{path}:{lineno}: not UTF-8 text (byte {skipped + err.start + 1} of the line)") from None
            tokens = line.split()
            if not tokens or tokens[0].startswith("#"):
                continue
            where = f"{path}:{lineno}"
            tag = tokens[0]
            if tag not in _TOKENS:
                raise ValueError(
                    f"{where}: unsupported tag {tag[:40]!r} (supported: {', '.join(_TOKENS)})"
                )
            expected = _TOKENS[tag]
            if expected is not None and len(tokens) != expected:
                raise ValueError(
                    f"{where}: {tag} needs {expected - 1} values, got {len(tokens) - 1}"
                )
            if tag == "VERTEX_SE2":
                vid = _parse_int(tokens[1], where)
                if vid in vertices:
                    raise ValueError(
                        f"{where}: duplicate vertex {vid} (first defined on line {vertices[vid][1]})"
                    )
                vertices[vid] = (_parse_floats(tokens[2:], where), lineno)
            elif tag == "FIX":
                if len(tokens) < 2:
                    raise ValueError(f"{where}: FIX needs at least one vertex id")
                fixed.extend((_parse_int(t, where), lineno) for t in tokens[1:])
            else:
                a, b = _parse_int(tokens[1], where), _parse_int(tokens[2], where)
                if a == b:
                    raise ValueError(f"{where}: edge connects vertex {a} to itself")
                dim = 3 if tag == "EDGE_SE2" else 2
                values = _parse_floats(tokens[3:], where)
                info = _upper_to_matrix(values[dim:], dim)
                if len(not_positive_definite(info[None])):
                    raise ValueError(f"{where}: information matrix is not positive definite")
                (edges if tag == "EDGE_SE2" else places).append((a, b, values[:dim], info, lineno))

    if not edges and not vertices:
        raise ValueError(f"{path}: no VERTEX_SE2 or EDGE_SE2 lines")
    if vertices:
        ids = np.array(sorted(vertices), dtype=np.int64)
        for a, b, _, _, lineno in edges + places:
            for v in (a, b):
                if v not in vertices:
                    raise ValueError(f"{path}:{lineno}: edge to unknown vertex {v}")
        poses = np.array([vertices[v][0] for v in ids], dtype=float)
    else:
        ids = np.array(sorted({v for e in edges + places for v in e[:2]}), dtype=np.int64)
        poses = None
    index = {int(v): k for k, v in enumerate(ids)}
    for v, lineno in fixed:
        if v not in index:
            raise ValueError(f"{path}:{lineno}: FIX of unknown vertex {v}")
        if index[v] != 0:
            raise ValueError(
                f"{path}:{lineno}: FIX {v} is not supported: the gauge is always the first vertex "
                f"(id {int(ids[0])})"
            )

    i = np.array([index[e[0]] for e in edges], dtype=np.int64)
    j = np.array([index[e[1]] for e in edges], dtype=np.int64)
    z = np.array([e[2] for e in edges], dtype=float).reshape(-1, 3)
    info = np.array([e[3] for e in edges], dtype=float).reshape(-1, 3, 3)
    if poses is None:
        try:
            poses = chained_poses(len(ids), i, j, z)
        except ValueError as err:
            raise ValueError(f"{path}: cannot chain an initial estimate: {err}") from None
    return PoseGraph(
        poses=poses,
        i=i,
        j=j,
        measurements=z,
        information=info,
        ids=ids,
        position_i=np.array([index[e[0]] for e in places], dtype=np.int64),
        position_j=np.array([index[e[1]] for e in places], dtype=np.int64),
        position_measurements=np.array([e[2] for e in places], dtype=float).reshape(-1, 2),
        position_information=np.array([e[3] for e in places], dtype=float).reshape(-1, 2, 2),
    )


def _fmt(values) -> str:
    # repr() of a Python float is the shortest string that parses back to the same double, which
    # makes the round trip exact.
    return " ".join(repr(float(v)) for v in values)


def format_g2o(graph: PoseGraph) -> str:
    """The g2o text of ``graph`` (what :func:`write_g2o` writes)."""
    ids = graph.ids
    lines = [f"VERTEX_SE2 {int(ids[k])} {_fmt(graph.poses[k])}" for k in range(graph.n_poses)]
    iu3 = np.triu_indices(3)
    for e in range(graph.n_edges):
        lines.append(
            f"EDGE_SE2 {int(ids[graph.i[e]])} {int(ids[graph.j[e]])} "
            f"{_fmt(graph.measurements[e])} {_fmt(graph.information[e][iu3])}"
        )
    iu2 = np.triu_indices(2)
    for e in range(graph.n_position_edges):
        lines.append(
            f"EDGE_PLACE_XY {int(ids[graph.position_i[e]])} {int(ids[graph.position_j[e]])} "
            f"{_fmt(graph.position_measurements[e])} {_fmt(graph.position_information[e][iu2])}"
        )
    return "\n".join(lines) + "\n"


def write_g2o(graph: PoseGraph, path: str | os.PathLike) -> None:
    """Write ``graph`` atomically: a temporary file in the same directory, then ``os.replace``.

    A reader never sees a half-written file, and a failure leaves any previous file untouched.
    """
    path = Path(path)
    text = format_g2o(graph)
    write_atomically(path, text)
