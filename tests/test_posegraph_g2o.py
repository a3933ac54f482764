"""g2o reading and writing: exact round trip, chained estimates, clear errors for corrupt files."""

import os

import numpy as np
import pytest

from slam_gym.posegraph import PoseGraph, format_g2o, manhattan_world, read_g2o, write_g2o
from slam_gym import se2

from conftest import SHARED_POSEGRAPHS as SHARED

GOOD = """VERTEX_SE2 0 0.0 0.0 0.0
VERTEX_SE2 1 1.0 0.0 0.5
VERTEX_SE2 2 1.5 0.7 1.0
EDGE_SE2 0 1 1.0 0.0 0.5 100.0 0.0 0.0 100.0 0.0 400.0
EDGE_SE2 1 2 0.8 0.3 0.5 100.0 1.0 2.0 100.0 3.0 400.0
"""


def assert_same_graph(a: PoseGraph, b: PoseGraph):
    for name in ("poses", "i", "j", "measurements", "information", "ids", "position_i",
                 "position_j", "position_measurements", "position_information"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        assert np.array_equal(x, y), name


def test_round_trip_is_exact(tmp_path):
    graph, _ = manhattan_world(60, seed=4, place_edges=True)
    rng = np.random.default_rng(1)
    # Awkward doubles (not representable in few digits) must survive the text form bit for bit.
    graph = graph.with_poses(graph.poses + rng.normal(size=graph.poses.shape) * 1e-3)
    path = tmp_path / "g.g2o"
    write_g2o(graph, path)
    back = read_g2o(path)
    assert_same_graph(graph, back)
    write_g2o(back, tmp_path / "h.g2o")
    assert (tmp_path / "h.g2o").read_text() == path.read_text()


@pytest.mark.parametrize("name", ["CSAIL", "FR079", "M3500"])
def test_shared_graphs_read_and_round_trip(tmp_path, name):
    graph = read_g2o(SHARED / f"{name}.g2o")
    expected = {"CSAIL": (1045, 1172), "FR079": (989, 1217), "M3500": (3500, 5453)}[name]
    assert (graph.n_poses, graph.n_edges) == expected
    write_g2o(graph, tmp_path / "out.g2o")
    assert_same_graph(graph, read_g2o(tmp_path / "out.g2o"))


def test_information_upper_triangle_order(tmp_path):
    path = tmp_path / "g.g2o"
    path.write_text(GOOD)
    g = read_g2o(path)
    assert np.array_equal(g.information[1], [[100.0, 1.0, 2.0], [1.0, 100.0, 3.0], [2.0, 3.0, 400.0]])
    assert np.array_equal(g.ids, [0, 1, 2])


def test_edges_only_file_gets_odometry_chain(tmp_path):
    path = tmp_path / "e.g2o"
    lines = [line for line in GOOD.splitlines() if line.startswith("EDGE")]
    # A loop closure listed first must not seed pose 2: the chain 0 -> 1 -> 2 does.
    lines.insert(0, "EDGE_SE2 0 2 5.0 5.0 0.0 1.0 0.0 0.0 1.0 0.0 1.0")
    path.write_text("\n".join(lines) + "\n")
    g = read_g2o(path)
    z = g.measurements
    expected = np.array([[0.0, 0.0, 0.0], z[1], se2.compose(z[1], z[2])])
    assert np.allclose(g.poses, expected, atol=1e-15)


def test_edges_only_shared_graph_matches_chained_odometry():
    g = read_g2o(SHARED / "CSAIL.g2o")  # CSAIL has no VERTEX lines
    odo = [np.flatnonzero((g.i == k) & (g.j == k + 1))[0] for k in range(5)]
    x = np.zeros(3)
    for k, e in enumerate(odo):
        x = se2.compose(x, g.measurements[e])
        assert np.allclose(g.poses[k + 1], x)


def test_vertices_sorted_by_id_and_ids_kept(tmp_path):
    path = tmp_path / "g.g2o"
    path.write_text(
        "VERTEX_SE2 7 1 0 0\nVERTEX_SE2 3 0 0 0\nEDGE_SE2 3 7 1 0 0 1 0 0 1 0 1\n"
    )
    g = read_g2o(path)
    assert np.array_equal(g.ids, [3, 7])
    assert (g.i[0], g.j[0]) == (0, 1)
    write_g2o(g, tmp_path / "o.g2o")
    assert "EDGE_SE2 3 7 " in (tmp_path / "o.g2o").read_text()


CORRUPT = [
    ("VERTEX_SE2 0 0 0\n", 1, "needs 4 values"),
    ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 x\n", 2, "non-numeric"),
    ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 0 1 0 0\n", 2, "duplicate vertex 0"),
    ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\n\nEDGE_SE2 0 1 1 0 0 1 0 0 -1 0 1\n", 4, "not positive definite"),
    ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 2 0 1 0 1\n", 3, "not positive definite"),
    ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 5 1 0 0 1 0 0 1 0 1\n", 3, "unknown vertex 5"),
    ("VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0\n", 2, "needs 11 values"),
    ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 nan\n", 2, "non-finite"),
    ("VERTEX_SE2 0.5 0 0 0\n", 1, "not an integer"),
    ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 1 1 1 0 0 1 0 0 1 0 1\n", 3, "to itself"),
    ("VERTEX_SE2 0 0 0 0\nVERTEX_XY 1 1 0\n", 2, "unsupported tag 'VERTEX_XY'"),
    ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nFIX 1\n", 3, "FIX 1 is not supported"),
    ("EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 2 3 1 0 0 1 0 0 1 0 1\n", None, "not connected"),
    ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 9223372036854775808 1 0 0\n", 2, "outside the 64-bit range"),
]


@pytest.mark.parametrize("text,line,message", CORRUPT)
def test_corrupt_files_name_file_and_line(tmp_path, text, line, message):
    path = tmp_path / "bad.g2o"
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        read_g2o(path)
    msg = str(info.value)
    assert message in msg
    assert str(path) in msg
    if line is not None:
        assert f"{path}:{line}:" in msg


def test_non_utf8_bytes_name_file_and_line(tmp_path):
    path = tmp_path / "bad.g2o"
    path.write_bytes(b"VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 \xff 0 0\n")
    with pytest.raises(ValueError, match=f"{path}:2: not UTF-8"):
        read_g2o(path)


def test_a_byte_order_mark_and_a_badly_conditioned_positive_definite_information_are_accepted(tmp_path):
    path = tmp_path / "bom.g2o"
    path.write_bytes("\ufeffVERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1e13 0 0 1 0 1\n".encode())
    g = read_g2o(path)
    assert g.n_poses == 2 and g.information[0, 0, 0] == 1e13


def test_fix_on_first_vertex_is_accepted(tmp_path):
    path = tmp_path / "g.g2o"
    path.write_text(GOOD + "FIX 0\n")
    g = read_g2o(path)
    assert g.n_poses == 3


def test_empty_file_is_rejected(tmp_path):
    path = tmp_path / "empty.g2o"
    path.write_text("# nothing\n\n")
    with pytest.raises(ValueError, match="no VERTEX_SE2"):
        read_g2o(path)


def test_write_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "g.g2o"
    path.write_text("old contents\n")
    graph, _ = manhattan_world(10, seed=0)

    def failing_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError):
        write_g2o(graph, path)
    monkeypatch.undo()
    assert path.read_text() == "old contents\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.g2o"]
    old_umask = os.umask(0o022)
    try:
        write_g2o(graph, path)
    finally:
        os.umask(old_umask)
    assert path.read_text() == format_g2o(graph)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.g2o"]
    # Permissions of a plain open(), not mkstemp's 0600.
    assert path.stat().st_mode & 0o777 == 0o644


def test_a_line_too_long_for_g2o_is_refused_naming_file_and_line(tmp_path):
    from slam_gym.posegraph.g2o import MAX_LINE_BYTES

    p = tmp_path / "long.g2o"
    p.write_bytes(b"VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 " + b"1 " * MAX_LINE_BYTES + b"\n")
    with pytest.raises(ValueError, match=r"long.g2o:2: a line of more than"):
        read_g2o(p)
