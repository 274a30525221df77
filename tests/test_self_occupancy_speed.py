"""The self-occupancy union's speed-ups change nothing: with the strips merged on a second
thread the union is the one computed in turn, vertex for vertex, and the vectorised helpers
equal numpy's reductions."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from proprioslam import self_occupancy as so
from proprioslam.robot import RobotModel, footprint_corners

ROBOT = RobotModel()


def _sweep(seed: int, n: int) -> np.ndarray:
    """Footprints of a body creeping along a 6 m band: heavy overlap, edges on both sides."""
    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(0.0, 6.0, n))
    poses = np.column_stack(
        [x, 0.1 * np.sin(3.0 * x) + rng.normal(0, 0.03, n), rng.normal(0, 0.4, n)]
    )
    return footprint_corners(poses, ROBOT.segment_length, ROBOT.segment_width)


def test_rectangle_helpers_equal_numpy_reductions_bit_for_bit():
    corners = _sweep(3, 2000) + np.random.default_rng(1).normal(0, 1e-3, (2000, 4, 2))
    assert np.array_equal(so._corner_min(corners), corners.min(axis=1))
    assert np.array_equal(so._corner_max(corners), corners.max(axis=1))
    e = corners[:, 0] - corners[:, 1]
    assert np.array_equal(so._norm2(e), np.linalg.norm(e, axis=1))
    ctr = so._rectangles(corners)[0]
    assert np.array_equal(ctr, corners.mean(axis=1))
    # the jittered quadrilaterals are not rectangles, the clean ones are
    assert not so._rectangles(corners)[5].any()
    assert so._rectangles(_sweep(3, 50))[5].all()


@pytest.mark.parametrize("seed", [0, 1])
def test_union_with_a_second_thread_equals_the_union_in_turn_exactly(seed, monkeypatch):
    corners = _sweep(seed, 3000)
    plain = shapely.union_all(shapely.polygons(corners))
    monkeypatch.setattr(so, "_WORKERS", 1)  # every piece in turn, in this thread
    serial = so.union_footprints(corners)
    monkeypatch.setattr(so, "_WORKERS", 2)  # the strips on a second thread
    threaded = so.union_footprints(corners)
    # the same GEOS calls on the same inputs: the same geometry, vertex for vertex (the
    # free space's simplification depends on the vertex order, so nothing less would do)
    assert threaded.equals_exact(serial, 0.0)
    assert shapely.get_coordinates(threaded).tolist() == shapely.get_coordinates(serial).tolist()
    assert serial.symmetric_difference(plain).area < 1e-10
    assert serial.area == pytest.approx(plain.area, rel=1e-12)


@pytest.mark.parametrize("workers", [1, 2])
def test_pieces_give_each_result_and_raise_a_piece_error(workers, monkeypatch):
    monkeypatch.setattr(so, "_WORKERS", workers)
    with so._Pieces() as pieces:
        futures = [pieces.submit(lambda i=i: i * i) for i in range(5)]
        assert [f.result() for f in futures] == [0, 1, 4, 9, 16]

    def boom():
        raise ValueError("bad piece")

    with so._Pieces() as pieces:
        failed = pieces.submit(boom)
        with pytest.raises(ValueError, match="bad piece"):
            failed.result()
