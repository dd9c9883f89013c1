"""Each kernel against the slow references, on odd grids with mass in corners and on edges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.reference import bayes_ref, detection_ref, diffuse_ref, footprint_ref, move_ref
from tagrl.env import kernels
from tagrl.env.motion import diffusion
from tests.support.files import random_maps

GRIDS = [(1, 1), (2, 3), (17, 23), (5, 40), (40, 5)]


@pytest.mark.parametrize(("h", "w"), GRIDS)
def test_diffuse_matches_reference(h, w):
    tpm = random_maps(h, w)
    out = kernels.diffuse(tpm)
    assert out.dtype == np.float32 and out.shape == tpm.shape
    np.testing.assert_allclose(out, diffuse_ref(tpm), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize(
    ("cell", "weight", "count"),
    [((0, 0), 1 / 4, 4), ((0, 3), 1 / 6, 6), ((3, 0), 1 / 6, 6), ((6, 8), 1 / 4, 4),
     ((3, 4), 1 / 9, 9)],
)
def test_diffuse_point_mass_weights(cell, weight, count):
    """Eq. 1's boundary rule on a 7x9 grid: a point mass spreads to the cells whose in-bounds
    neighbourhood holds it, each getting 1/(that cell's count)."""
    tpm = np.zeros((1, 7, 9), np.float32)
    tpm[0, cell[0], cell[1]] = 1.0
    out = kernels.diffuse(tpm)[0]
    assert np.count_nonzero(out) == count
    assert out[cell] == pytest.approx(weight, rel=1e-6)
    # Each receiving cell gets 1/9 inside, 1/6 on an edge, 1/4 in a corner.
    for i, j in zip(*np.nonzero(out), strict=True):
        n_rows = 1 + (i > 0) + (i < 6)
        n_cols = 1 + (j > 0) + (j < 8)
        assert out[i, j] == pytest.approx(1.0 / (n_rows * n_cols), rel=1e-6)


def test_diffuse_keeps_uniform_map_and_fixes_nothing_else():
    tpm = np.full((2, 17, 23), 0.3, np.float32)
    np.testing.assert_allclose(kernels.diffuse(tpm), 0.3, rtol=1e-6)


@pytest.mark.parametrize(("h", "w"), GRIDS)
@pytest.mark.parametrize("radius", [1, 3])
def test_footprint_matches_reference(h, w, radius):
    rng = np.random.default_rng(1)
    corners = [(0.0, 0.0), (w, h), (w, 0.0), (0.0, h), (w / 2, h / 2)]
    pos = np.array([*corners, tuple(rng.random(2) * (w, h))], np.float32)
    mask = kernels.footprint_mask(pos, radius, h, w)
    for e, (x, y) in enumerate(pos):
        np.testing.assert_array_equal(mask[e], footprint_ref(float(x), float(y), radius, h, w))


@pytest.mark.parametrize(("h", "w"), GRIDS)
def test_detection_probability_matches_reference(h, w):
    tpm = random_maps(h, w)
    rng = np.random.default_rng(2)
    footprint = rng.random(tpm.shape) < 0.3
    footprint[:, 0, 0] = footprint[:, -1, -1] = True
    p = kernels.detection_probability(tpm, footprint, 0.85)
    ref = [detection_ref(tpm[e], footprint[e], 0.85) for e in range(tpm.shape[0])]
    np.testing.assert_allclose(p, ref, rtol=1e-12)


@pytest.mark.parametrize(("h", "w"), GRIDS)
@pytest.mark.parametrize("tp", [0.1, 0.5, 0.9])
def test_bayes_update_matches_reference(h, w, tp):
    tpm = random_maps(h, w)
    rng = np.random.default_rng(3)
    footprint = rng.random(tpm.shape) < 0.5
    footprint[:, 0, 0] = True
    out = kernels.bayes_update(tpm, footprint, tp)
    assert out.dtype == np.float32
    for e in range(tpm.shape[0]):
        np.testing.assert_allclose(out[e], bayes_ref(tpm[e], footprint[e], tp), rtol=1e-6)
    np.testing.assert_array_equal(out[~footprint], tpm[~footprint])


def test_bayes_update_analytic():
    """A miss lowers belief: 0.5 -> tp; 0 and 1 are fixed points."""
    tpm = np.array([[[0.5, 0.0, 1.0]]], np.float32)
    out = kernels.bayes_update(tpm, np.ones_like(tpm, bool), 0.2)
    np.testing.assert_allclose(out[0, 0], [0.2, 0.0, 1.0], rtol=1e-6)


def test_move_uavs_matches_reference_and_stays_inside():
    rng = np.random.default_rng(4)
    e, n, w, h = 50, 3, 17, 23
    pos = (rng.random((e, n, 2)) * (w, h)).astype(np.float32)
    pos[0, 0] = (0.1, 0.1)  # pushed out of the corner below
    heading = rng.uniform(-math.pi, math.pi, (e, n)).astype(np.float32)
    heading[0, 0] = -3 * math.pi / 4
    speed = rng.uniform(0.5, 2.0, (e, n)).astype(np.float32)
    controls = rng.uniform(-1, 1, (e, n, 2)).astype(np.float32)
    args = (0.5, 0.25, 0.5, 2.0, w, h)
    p2, a2, v2 = kernels.move_uavs(pos, heading, speed, controls, *args)
    assert (p2[..., 0] >= 0).all() and (p2[..., 0] <= w).all()
    assert (p2[..., 1] >= 0).all() and (p2[..., 1] <= h).all()
    np.testing.assert_array_equal(p2[0, 0], [0.0, 0.0])
    for k in range(e):
        for u in range(n):
            x, y, a, v = move_ref(float(pos[k, u, 0]), float(pos[k, u, 1]), float(heading[k, u]),
                                  float(speed[k, u]), float(controls[k, u, 0]),
                                  float(controls[k, u, 1]), *args)
            np.testing.assert_allclose([p2[k, u, 0], p2[k, u, 1], v2[k, u]], [x, y, v],
                                       rtol=1e-5, atol=1e-5)
            assert math.cos(a2[k, u]) == pytest.approx(math.cos(a), abs=1e-5)
            assert math.sin(a2[k, u]) == pytest.approx(math.sin(a), abs=1e-5)
            assert -math.pi <= a2[k, u] < math.pi + 1e-6


def test_true_target_walk_stays_in_bounds_and_is_uniform():
    """The hidden target moves to one of its in-bounds 3x3 cells with equal probability."""
    e, h, w = 20000, 5, 4
    target = np.zeros((e, 2), np.int32)  # the corner: 4 possible cells
    rng = np.random.default_rng(5)
    pos = np.full((e, 1, 2), 100.0, np.float32)  # UAV far away: never detected
    found = diffusion.true_target_step(target, pos, np.ones(e, bool), rng.random(e),
                                     rng.random((e, 1)), 1, 0.9, h, w)
    assert not found.any()
    cells, counts = np.unique(target[:, 0] * w + target[:, 1], return_counts=True)
    np.testing.assert_array_equal(cells, [0, 1, w, w + 1])
    np.testing.assert_allclose(counts / e, 0.25, atol=0.015)


def test_true_target_detected_with_precision():
    e = 20000
    target = np.full((e, 2), 2, np.int32)
    pos = np.full((e, 1, 2), 2.5, np.float32)  # radius 2 covers every cell it can reach
    rng = np.random.default_rng(6)
    found = diffusion.true_target_step(target, pos, np.ones(e, bool), rng.random(e),
                                     rng.random((e, 1)), 2, 0.7, 5, 5)
    assert found.mean() == pytest.approx(0.7, abs=0.015)
