"""`jaxuav.pareto` on hand-computed examples: weight grids, dominance, hypervolume,
normalisation, expected utility and the front plots."""

import numpy as np
import pytest

from jaxuav.pareto import (
    Normalisation,
    expected_utility,
    hypervolume,
    nondominated,
    plot_front,
    set_expected_utility,
    simplex_grid,
)

pytest.importorskip("moocore")


@pytest.mark.parametrize("k, count", [(2, 3), (3, 6), (5, 15)])
def test_simplex_grid_counts_and_rows(k, count):
    grid = simplex_grid(k)
    assert grid.shape == (count, 3)
    np.testing.assert_allclose(grid.sum(axis=1), 1.0)
    assert (grid >= 0).all()
    assert len({tuple(row) for row in grid}) == count
    np.testing.assert_allclose(grid * (k - 1), np.round(grid * (k - 1)), atol=1e-12)
    np.testing.assert_array_equal(grid, simplex_grid(k))


def test_simplex_grid_corners_and_midpoints():
    np.testing.assert_array_equal(simplex_grid(2), np.eye(3))
    rows = {tuple(r) for r in simplex_grid(3)}
    assert rows == {(1, 0, 0), (0, 1, 0), (0, 0, 1), (0.5, 0.5, 0), (0.5, 0, 0.5), (0, 0.5, 0.5)}
    assert simplex_grid(3, size=2).tolist() == [[1, 0], [0.5, 0.5], [0, 1]]


@pytest.mark.parametrize("bad", [1, 0, -3, 2.5, True])
def test_simplex_grid_rejects_bad_k(bad):
    with pytest.raises(ValueError, match="--weights-grid"):
        simplex_grid(bad)


def test_nondominated_hand_set():
    pts = [[1, 0, 0], [0, 1, 0], [0.5, 0.5, 0], [0.4, 0.4, 0], [0, 0, 1]]
    assert nondominated(pts).tolist() == [True, True, True, False, True]
    assert nondominated([[1, 2], [2, 1], [1, 1], [2, 1]]).tolist() == [True, True, False, True]
    assert nondominated(np.zeros((0, 3))).shape == (0,)


def test_hypervolume_2d_by_hand():
    norm = Normalisation(lower=np.zeros(2), upper=np.ones(2), margin=0.0)
    # Union of [0,1]x[0,0.5] and [0,0.5]x[0,1]: 0.5 + 0.5 - 0.25.
    assert hypervolume([[1, 0.5], [0.5, 1]], norm) == pytest.approx(0.75)
    assert hypervolume([[1, 0.5], [0.5, 1], [0.4, 0.4]], norm) == pytest.approx(0.75)
    assert hypervolume(np.zeros((0, 2)), norm) == 0.0


def test_hypervolume_3d_margin_and_scale():
    norm = Normalisation(lower=np.zeros(3), upper=np.ones(3), margin=0.1)
    assert hypervolume([[1, 1, 1]], norm) == pytest.approx(1.1 ** 3)
    assert hypervolume([[1, 1, 1], [0.5, 0.2, 0.9]], norm) == pytest.approx(1.1 ** 3)
    # Raw units: each objective is divided by its range, so the value is unit-free.
    wide = Normalisation(lower=np.array([-10.0, 0, 0]), upper=np.array([10.0, 1, 1]), margin=0.1)
    assert hypervolume([[10, 1, 1]], wide) == pytest.approx(1.1 ** 3)
    assert hypervolume([[0, 1, 1]], wide) == pytest.approx(0.6 * 1.1 ** 2)


def test_normalisation_of_union_and_constant_objective():
    a = np.array([[0.0, 5.0, 2.0], [4.0, 1.0, 2.0]])
    b = np.array([[-2.0, 3.0, 2.0]])
    norm = Normalisation.of(a, b, margin=0.2)
    np.testing.assert_array_equal(norm.lower, [-2, 1, 2])
    np.testing.assert_array_equal(norm.upper, [4, 5, 2])
    assert norm.margin == 0.2
    out = norm.apply(np.concatenate([a, b]))
    assert np.isfinite(out).all()
    np.testing.assert_allclose(out, [[1 / 3, 1, 0], [1, 0, 0], [0, 0.5, 0]])
    with pytest.raises(ValueError):
        Normalisation.of(np.zeros((0, 3)))


def test_expected_utilities_by_hand():
    w = np.array([[1.0, 0, 0], [0, 0.5, 0.5]])
    j = np.array([[2.0, 9, 9], [9, 1, 3]])
    assert expected_utility(w, j) == pytest.approx((2 + 2) / 2)
    pts = np.array([[2.0, 0, 0], [0, 1, 3], [1, 1, 1]])
    # w0 picks [2,0,0] (2); w1 picks [0,1,3] (2).
    assert set_expected_utility(w, pts) == pytest.approx(2.0)
    assert set_expected_utility(w, pts[2:]) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        expected_utility(w, j[:1])


def test_plot_front_writes_pngs(tmp_path):
    sets = {"fixed": np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [0.2, 0.2, 0.2]]),
            "conditioned": np.array([[0.8, 0.3, 0.1], [0.3, 0.8, 0.3]])}
    p2, p3 = tmp_path / "front_2d.png", tmp_path / "front_3d.png"
    plot_front(sets, p2, p3, title="test")
    for p in (p2, p3):
        assert p.stat().st_size > 1000
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
