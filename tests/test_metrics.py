"""Metrics against closed-form cases.

Sampling facts used below (points i.i.d. uniform on a surface of area A, n samples; locally a 2D
Poisson process of density n / A): the distance from a point to the nearest sample is Rayleigh
with E[d] = 0.5 sqrt(A / n) and P(d > t) = exp(-n pi t^2 / A). Hence, for a surface against an
independent sampling of itself, CD = sqrt(A / n) (the "floor": 0.0032 for A = 1 at 100k samples,
0.0056 for a sphere of diameter 1) and F@tau = 100 (1 - exp(-n pi tau^2 / A)). For a flat surface
against its copy shifted by s along its normal, every NN distance is sqrt(s^2 + d^2), so
CD ≈ 2 s + A / (pi n s) for s much larger than the sample spacing.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.ndimage import gaussian_filter

from dhsp_lite.evaluation.metrics import (
    chamfer_distance,
    earth_movers_distance,
    fscore,
    geometry_metrics,
    gt_normalization,
    mask_iou,
    normal_consistency,
    precision_recall,
    psnr,
    sample_with_normals,
    ssim,
)
from dhsp_lite.evaluation.niqe import MIN_SIZE, niqe, pristine_model

N = 100_000


def _square(z: float = 0.0) -> trimesh.Trimesh:
    """Unit square in the plane z, area 1, already in the scoring frame (longest side 1)."""
    v = np.array([[-0.5, -0.5, z], [0.5, -0.5, z], [0.5, 0.5, z], [-0.5, 0.5, z]])
    return trimesh.Trimesh(vertices=v, faces=[[0, 1, 2], [0, 2, 3]], process=False)


def _sphere(radius: float) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=5, radius=radius)


# ----------------------------------------------------------------------------- sampling


def test_sampling_is_uniform_deterministic_and_on_the_surface():
    mesh = trimesh.creation.box(extents=(2.0, 1.0, 0.5))
    p1, n1 = sample_with_normals(mesh, 20_000, seed=3)
    p2, _ = sample_with_normals(mesh, 20_000, seed=3)
    p3, _ = sample_with_normals(mesh, 20_000, seed=4)
    assert np.array_equal(p1, p2) and not np.array_equal(p1, p3)
    # every sample lies on a face of the box, and its normal is that face's axis
    half = np.array([1.0, 0.5, 0.25])
    on_face = np.isclose(np.abs(p1), half, atol=1e-9)
    assert on_face.any(axis=1).all()
    assert np.allclose(np.linalg.norm(n1, axis=1), 1.0)
    # share of samples on the two 2x1 faces (z = ±0.25) = their share of the area, 4/7 (binomial sd 0.0035)
    area_share = 2 * 2.0 / (2 * (2.0 + 1.0 + 0.5))
    assert abs(on_face[:, 2].mean() - area_share) < 0.015


def test_gt_normalization_maps_box_to_unit():
    gt = trimesh.creation.box(extents=(4.0, 2.0, 1.0))
    gt.apply_translation([10.0, -3.0, 5.0])
    v = gt_normalization(gt).apply(gt.vertices)
    assert np.allclose(v.min(axis=0) + v.max(axis=0), 0.0)
    assert np.isclose((v.max(axis=0) - v.min(axis=0)).max(), 1.0)


# ----------------------------------------------------------------------------- geometry


def test_identical_meshes_score_the_sampling_floor():
    # sphere of diameter 1 after normalisation: A = pi * 0.25 * 4 = pi (icosphere: 0.1 % less)
    gt = _sphere(3.0)  # any size: the GT frame rescales it
    m = geometry_metrics(gt, gt, n_samples=N, emd_samples=0)
    area = gt_normalization(gt).apply_mesh(gt).area
    assert m["cd"] == pytest.approx(math.sqrt(area / N), rel=0.03)
    assert m["f1"] == pytest.approx(100 * (1 - math.exp(-N * math.pi * 0.01**2 / area)), abs=0.05)
    assert m["f05"] == pytest.approx(100 * (1 - math.exp(-N * math.pi * 0.005**2 / area)), abs=1.0)
    assert m["nc"] > 0.999
    assert math.isnan(m["emd"])


def test_identical_square_cd_is_the_documented_floor():
    m = geometry_metrics(_square(), _square(), n_samples=N, emd_samples=0)
    assert m["cd"] == pytest.approx(math.sqrt(1 / N), rel=0.03)  # 0.0032: docs/EVALUATION.md's "about 0.003"
    assert m["f1"] > 99.99 and m["nc"] == pytest.approx(1.0)


@pytest.mark.parametrize("gap", [0.004, 0.02])
def test_concentric_spheres(gap):
    # GT radius 1 -> box side 2 -> scale 1/2: a radial gap d becomes d / 2 in the scoring frame
    r = 1.0
    d = 2 * gap
    m = geometry_metrics(_sphere(r + d), _sphere(r), n_samples=N, emd_samples=0)
    if gap > 0.01:  # every NN distance >= gap > tau: nothing within tau
        assert m["cd"] == pytest.approx(2 * gap, rel=0.02)
        assert m["f1"] == 0.0 and m["f05"] == 0.0 and m["precision1"] == 0.0
    else:  # gap << tau: P(d > tau) = exp(-n pi (tau^2 - gap^2) / A) = e^-8.4
        assert m["f1"] > 99.9
        assert m["f05"] < m["f1"]
    assert m["nc"] > 0.999


def test_shifted_square_along_normal():
    s = 0.01
    m = geometry_metrics(_square(s), _square(), n_samples=N, emd_samples=0)
    expected = 2 * s + 1.0 / (math.pi * N * s)  # = 0.02032
    assert m["cd"] == pytest.approx(expected, rel=0.01)
    assert m["f1"] == 0.0  # every distance >= s = tau
    assert m["nc"] == pytest.approx(1.0)


def test_emd_identical_small_and_shift_bounded():
    s = 0.05
    same = geometry_metrics(_square(), _square(), n_samples=2000, emd_samples=2000)
    shifted = geometry_metrics(_square(s), _square(), n_samples=2000, emd_samples=2000)
    # same seeds -> the shifted samples are the unshifted ones moved by s: s <= EMD <= EMD_0 + s
    assert same["emd"] < 0.04
    assert s - 1e-12 <= shifted["emd"] <= same["emd"] + s + 1e-12
    assert shifted["emd"] > same["emd"]


def test_emd_of_a_translated_copy_is_the_translation():
    # by convexity of the norm, the identity matching is optimal for a pure translation
    rng = np.random.default_rng(0)
    a = rng.random((300, 3))
    t = np.array([0.02, -0.01, 0.03])
    assert earth_movers_distance(a, rng.permutation(a + t)) == pytest.approx(np.linalg.norm(t), rel=1e-9)
    with pytest.raises(ValueError, match="equal size"):
        earth_movers_distance(a, a[:10])


def test_point_helpers_closed_form():
    a = np.zeros((1, 3))
    b = np.array([[0.0, 0.0, 0.02], [1.0, 0.0, 0.0]])
    # a->b: 0.02; b->a: (0.02 + 1) / 2
    assert chamfer_distance(a, b) == pytest.approx(0.02 + 0.51)
    assert precision_recall(a, b, 0.05) == (1.0, 0.5)
    assert fscore(a, b, 0.05) == pytest.approx(100 * 2 * 0.5 / 1.5)
    assert fscore(a, b, 0.01) == 0.0
    na = np.array([[0.0, 0.0, 1.0]])
    nb = np.array([[0.0, 0.0, -1.0], [0.6, 0.8, 0.0]])
    # a's neighbour is b0 (|cos| 1); b0 -> a (1), b1 -> a (0): mean (1 + 0.5) / 2
    assert normal_consistency(a, na, b, nb) == pytest.approx(0.75)


def test_geometry_metrics_rejects_empty_mesh():
    empty = trimesh.Trimesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), dtype=int))
    with pytest.raises(ValueError, match="no faces"):
        geometry_metrics(empty, _square(), n_samples=100, emd_samples=0)


# ----------------------------------------------------------------------------- images


def test_psnr_closed_form():
    a = np.zeros((8, 8, 3))
    assert psnr(a, a) == float("inf")
    assert psnr(a, a + 0.1) == pytest.approx(20.0)  # MSE 0.01
    assert psnr(a * 255, a * 255 + 25.5, max_value=255.0) == pytest.approx(20.0)
    b = a.copy()
    b[:4] = 0.5
    mask = np.zeros((8, 8), bool)
    mask[4:] = True
    assert psnr(a, b, mask=mask) == float("inf")  # differences only outside the mask
    mask[3] = True  # 8 of 40 pixels differ by 0.5: MSE 0.05
    assert psnr(a, b, mask=mask) == pytest.approx(10 * math.log10(1 / 0.05))
    with pytest.raises(ValueError, match="same shape"):
        psnr(a, a[:4])
    with pytest.raises(ValueError, match="no pixels"):
        psnr(a, b, mask=np.zeros((8, 8), bool))


def test_ssim_properties():
    rng = np.random.default_rng(0)
    img = gaussian_filter(rng.random((64, 64, 3)), (2, 2, 0))
    img = (img - img.min()) / (img.max() - img.min())
    assert ssim(img, img) == pytest.approx(1.0, abs=1e-12)
    # constant images: variances and covariance vanish, SSIM = (2xy + C1) / (x^2 + y^2 + C1)
    x, y, c1 = 0.3, 0.5, 0.01**2
    assert ssim(np.full((32, 32), x), np.full((32, 32), y)) == pytest.approx(
        (2 * x * y + c1) / (x * x + y * y + c1)
    )
    # symmetric, and decreasing in the noise level
    noisy = [np.clip(img + rng.normal(0, s, img.shape), 0, 1) for s in (0.02, 0.05, 0.1)]
    vals = [ssim(img, n) for n in noisy]
    assert ssim(noisy[0], img) == pytest.approx(vals[0])
    assert 1.0 > vals[0] > vals[1] > vals[2] > 0.0
    mask = np.zeros((64, 64), bool)
    mask[:, :32] = True
    half = img.copy()
    half[:, 48:] = 0.0  # changed far (> 5 px window radius) from the masked half
    assert ssim(img, half, mask=mask) == pytest.approx(1.0)


def test_ssim_matches_skimage():
    import skimage.metrics as skm  # in the test extra: this reference check must run, not skip
    rng = np.random.default_rng(1)
    a = gaussian_filter(rng.random((64, 64)), 1.5)
    b = np.clip(a + rng.normal(0, 0.05, a.shape), 0, 1)
    from dhsp_lite.evaluation.metrics import ssim_map

    ref = skm.structural_similarity(
        a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1.0
    )
    assert ssim_map(a, b)[5:-5, 5:-5].mean() == pytest.approx(ref, abs=1e-4)


def test_mask_iou():
    a = np.zeros((10, 10), bool)
    b = np.zeros((10, 10), bool)
    a[:5] = True  # 50 px
    b[:, :4] = True  # 40 px, 20 shared
    assert mask_iou(a, b) == pytest.approx(20 / 70)
    assert mask_iou(a, a) == 1.0
    assert mask_iou(np.zeros((3, 3), bool), np.zeros((3, 3), bool)) == 1.0


# ----------------------------------------------------------------------------- NIQE


def _natural_ish(seed: int, n: int = 384) -> np.ndarray:
    """A 1/f^1.2-amplitude random field (natural-image spectrum) with 20 hard-edged discs, in [0, 1]."""
    rng = np.random.default_rng(seed)
    f = np.fft.fftfreq(n)
    amp = 1.0 / np.maximum(np.hypot(*np.meshgrid(f, f)), 1.0 / n) ** 1.2
    x = np.real(np.fft.ifft2(amp * np.exp(2j * np.pi * rng.random((n, n)))))
    x = (x - x.min()) / (x.max() - x.min())
    yy, xx = np.mgrid[0:n, 0:n]
    for _ in range(20):
        cx, cy, r = rng.uniform(0, n), rng.uniform(0, n), rng.uniform(10, 60)
        x = np.where((xx - cx) ** 2 + (yy - cy) ** 2 < r * r, rng.uniform(0.1, 0.9) + 0.2 * (x - 0.5), x)
    return np.clip(x, 0.0, 1.0)


def _distort(img: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    sigma = (2.0, 2.0, 0.0)[: img.ndim]
    blurred = gaussian_filter(img, sigma)
    noisy = np.clip(img + np.random.default_rng(seed + 100).normal(0.0, 0.1, img.shape), 0.0, 1.0)
    return blurred, noisy


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_niqe_prefers_clean_procedural_images(seed):
    # 6 of 6 seeds pass at 384 px (16 patches); at 256 px (4 patches) NIQE is too noisy for this
    img = _natural_ish(seed)
    blurred, noisy = _distort(img, seed)
    clean = niqe(img)
    assert clean < niqe(blurred)
    assert clean < niqe(noisy)


GRACE = None
try:
    import matplotlib.cbook

    GRACE = Path(matplotlib.cbook.get_sample_data("grace_hopper.jpg", asfileobj=False))
except (ImportError, OSError, ValueError):
    GRACE = None


@pytest.mark.skipif(GRACE is None or not GRACE.exists(), reason="matplotlib sample image not available")
def test_niqe_on_a_photograph_and_against_scikit_video():
    img = np.asarray(Image.open(GRACE).convert("RGB"))  # (600, 512, 3) uint8
    blurred, noisy = _distort(img / 255.0, 0)
    clean = niqe(img)
    assert clean == pytest.approx(niqe(img / 255.0))
    assert clean < niqe(blurred) and clean < niqe(noisy)
    # reference: scikit-video 1.1.11's niqe() (patched for numpy 2: np.int -> int, scipy.misc.imresize ->
    # PIL bicubic) on the top-left 576x480 gray crop (whole patches, so the crop rule does not matter)
    gray = img.astype(np.float64) @ np.array([0.2989, 0.5870, 0.1140])
    assert niqe(gray[:576, :480] / 255.0) == pytest.approx(12.7506, rel=0.005)


def test_niqe_input_checks_and_model():
    mu, cov = pristine_model()
    assert mu.shape == (36,) and cov.shape == (36, 36) and np.allclose(cov, cov.T)
    with pytest.raises(ValueError, match="at least 192x192"):
        niqe(np.zeros((MIN_SIZE - 1, 300)))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        niqe(np.full((200, 200), 2.0))
    with pytest.raises(ValueError, match="image"):
        niqe(np.zeros((200, 200, 5)))
    assert math.isnan(niqe(np.zeros((200, 200))))  # a flat image has no statistics


def test_an_ablation_is_scored_as_its_preset() -> None:
    from dhsp_lite.config import load_preset, with_changes
    from dhsp_lite.evaluation.methods import score_config_for

    ci, default = load_preset("ci"), load_preset("default")
    assert score_config_for(with_changes(ci, {"prior2d.final_knn": None})) == score_config_for(ci)
    assert score_config_for(ci).n_samples < score_config_for(default).n_samples
    assert score_config_for(with_changes(default, {"prior3d.init": "hull"})) == score_config_for(default)
