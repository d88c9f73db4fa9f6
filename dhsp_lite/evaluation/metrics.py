"""Geometry and image metrics, as defined in ``docs/EVALUATION.md``.

Geometry: both meshes are moved into the ground truth's unit frame (box centre at the origin,
longest box side 1), sampled uniformly by area with fixed seeds, and compared with nearest
neighbours (scipy ``cKDTree``): Chamfer distance (not squared), F-score at 1 % and 0.5 %, normal
consistency, and an exact earth mover's distance on a smaller sample.

Images: PSNR, SSIM (Gaussian window, Wang et al. 2004) and mask IoU, each optionally restricted
to a pixel mask.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.ndimage import gaussian_filter
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from dhsp_lite.normalize import Normalization

KD_WORKERS = 2
F_TAU = 0.01
F_TAU_FINE = 0.005

# ----------------------------------------------------------------------------- sampling


def gt_normalization(gt: trimesh.Trimesh) -> Normalization:
    """Return the scoring frame of ``gt``: its box centre to the origin, its longest side to 1.

    Args:
        gt: the ground-truth mesh.

    Raises:
        ValueError: if the mesh has no vertices or no extent.
    """
    if len(gt.vertices) == 0:
        raise ValueError("ground-truth mesh has no vertices")
    return Normalization.fit(np.asarray(gt.vertices))


def sample_with_normals(mesh: trimesh.Trimesh, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Sample points uniformly by area on a mesh, with the normals of their faces.

    Args:
        mesh: a triangle mesh with at least one face of non-zero area.
        n: number of samples.
        seed: seed of the ``numpy.random.Generator``; the same seed gives the same samples.

    Returns:
        points: float64 array of shape (n, 3).
        normals: float64 array of shape (n, 3), unit face normals (zero for degenerate faces).

    Raises:
        ValueError: if ``n`` < 1 or the mesh has no area.
    """
    if n < 1:
        raise ValueError(f"number of samples must be positive, got {n}")
    if len(mesh.faces) == 0:
        raise ValueError("mesh has no faces to sample")
    tri = np.asarray(mesh.triangles, dtype=np.float64)  # (F, 3, 3)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    double_area = np.linalg.norm(cross, axis=1)
    total = double_area.sum()
    if not np.isfinite(total) or total <= 0.0:
        raise ValueError("mesh has zero surface area: cannot sample it")
    rng = np.random.default_rng(seed)
    face = rng.choice(len(tri), size=n, p=double_area / total)
    r1, r2 = rng.random(n), rng.random(n)
    s1 = np.sqrt(r1)
    w0, w1, w2 = 1.0 - s1, s1 * (1.0 - r2), s1 * r2
    t = tri[face]
    points = w0[:, None] * t[:, 0] + w1[:, None] * t[:, 1] + w2[:, None] * t[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        normals = cross / double_area[:, None]
    normals = np.nan_to_num(normals)[face]
    return points, normals


# ----------------------------------------------------------------------------- point metrics


def nearest(query: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest neighbour of each query point in ``reference``.

    Args:
        query: array of shape (N, 3).
        reference: array of shape (M, 3).

    Returns:
        distances (N,) (Euclidean) and indices (N,) into ``reference``.
    """
    dist, idx = cKDTree(reference).query(query, k=1, workers=KD_WORKERS)
    return dist, idx


def _matches(recon_pts: np.ndarray, gt_pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Nearest neighbours both ways: (d_rg (N,), i_rg (N,), d_gr (M,), i_gr (M,))."""
    d_rg, i_rg = nearest(recon_pts, gt_pts)
    d_gr, i_gr = nearest(gt_pts, recon_pts)
    return d_rg, i_rg, d_gr, i_gr


def _chamfer(d_rg: np.ndarray, d_gr: np.ndarray) -> float:
    return float(d_rg.mean() + d_gr.mean())


def _precision_recall(d_rg: np.ndarray, d_gr: np.ndarray, tau: float) -> tuple[float, float]:
    return float(np.mean(d_rg < tau)), float(np.mean(d_gr < tau))


def _normal_consistency(
    recon_normals: np.ndarray, gt_normals: np.ndarray, i_rg: np.ndarray, i_gr: np.ndarray
) -> float:
    c_rg = np.abs(np.sum(recon_normals * gt_normals[i_rg], axis=1)).mean()
    c_gr = np.abs(np.sum(gt_normals * recon_normals[i_gr], axis=1)).mean()
    return float((c_rg + c_gr) / 2.0)


def chamfer_distance(recon_pts: np.ndarray, gt_pts: np.ndarray) -> float:
    """Mean NN distance recon→GT plus mean NN distance GT→recon (Euclidean, not squared).

    Args:
        recon_pts: array of shape (N, 3).
        gt_pts: array of shape (M, 3).
    """
    d_rg, _, d_gr, _ = _matches(recon_pts, gt_pts)
    return _chamfer(d_rg, d_gr)


def _f_from_pr(precision: float, recall: float) -> float:
    if precision + recall == 0.0:
        return 0.0
    return 100.0 * 2.0 * precision * recall / (precision + recall)


def precision_recall(recon_pts: np.ndarray, gt_pts: np.ndarray, tau: float) -> tuple[float, float]:
    """Share of recon points within ``tau`` of GT (precision) and of GT points within ``tau`` of recon.

    Args:
        recon_pts: array of shape (N, 3).
        gt_pts: array of shape (M, 3).
        tau: distance threshold.

    Returns:
        (precision, recall), each in [0, 1].
    """
    d_rg, _, d_gr, _ = _matches(recon_pts, gt_pts)
    return _precision_recall(d_rg, d_gr, tau)


def fscore(recon_pts: np.ndarray, gt_pts: np.ndarray, tau: float = F_TAU) -> float:
    """F-score ×100 at threshold ``tau``: 2PR/(P+R) with P, R from :func:`precision_recall`.

    Args:
        recon_pts: array of shape (N, 3).
        gt_pts: array of shape (M, 3).
        tau: distance threshold (0.01 = 1 % of the GT's longest side in the scoring frame).
    """
    return _f_from_pr(*precision_recall(recon_pts, gt_pts, tau))


def normal_consistency(
    recon_pts: np.ndarray, recon_normals: np.ndarray, gt_pts: np.ndarray, gt_normals: np.ndarray
) -> float:
    """Mean |cos| between each sample's normal and its nearest sample's normal on the other surface.

    Averaged over both directions (recon→GT and GT→recon). Orientation is ignored.

    Args:
        recon_pts, recon_normals: arrays of shape (N, 3).
        gt_pts, gt_normals: arrays of shape (M, 3).
    """
    _, i_rg, _, i_gr = _matches(recon_pts, gt_pts)
    return _normal_consistency(recon_normals, gt_normals, i_rg, i_gr)


def earth_movers_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Exact EMD between two equal-size point sets: mean distance of the optimal one-to-one matching.

    Uses ``scipy.optimize.linear_sum_assignment`` on the (N, N) distance matrix; about 1 s at N = 2000.

    Args:
        a: array of shape (N, 3).
        b: array of shape (N, 3).

    Raises:
        ValueError: if the sets differ in size.
    """
    if len(a) != len(b):
        raise ValueError(f"EMD needs point sets of equal size, got {len(a)} and {len(b)}")
    cost = cdist(a, b)
    rows, cols = linear_sum_assignment(cost)
    return float(cost[rows, cols].mean())


# ----------------------------------------------------------------------------- mesh metrics


def geometry_metrics(
    recon: trimesh.Trimesh,
    gt: trimesh.Trimesh,
    n_samples: int = 100_000,
    emd_samples: int = 2000,
    seed: int = 0,
) -> dict[str, float]:
    """Score a reconstruction against the ground truth (``docs/EVALUATION.md``, *Geometry*).

    Both meshes are moved into the GT's scoring frame (:func:`gt_normalization`) first. The
    reconstruction is sampled with ``seed`` and the GT with ``seed + 1``, so a mesh scored against
    itself shows the sampling floor (CD ≈ 0.003 at 100k samples on a typical shape) rather than 0.
    EMD uses the first ``emd_samples`` of each sampling (they are i.i.d., hence a uniform sample).

    Args:
        recon: the reconstruction, in the same coordinates as ``gt``.
        gt: the ground-truth mesh.
        n_samples: samples per surface for CD, F-scores and NC.
        emd_samples: samples per surface for the EMD (≤ ``n_samples``); 0 skips it (NaN).
        seed: sampling seed.

    Returns:
        dict with ``cd``, ``f1`` (F-score ×100 at τ = 0.01), ``f05`` (τ = 0.005), ``precision1``,
        ``recall1`` (×100, at τ = 0.01), ``nc`` and ``emd``.

    Raises:
        ValueError: if a mesh has no faces or no area, or ``emd_samples`` > ``n_samples``.
    """
    if len(recon.faces) == 0:
        raise ValueError("reconstruction has no faces")
    if emd_samples > n_samples:
        raise ValueError(f"emd_samples ({emd_samples}) must not exceed n_samples ({n_samples})")
    norm = gt_normalization(gt)
    r_pts, r_nrm = sample_with_normals(norm.apply_mesh(recon), n_samples, seed)
    g_pts, g_nrm = sample_with_normals(norm.apply_mesh(gt), n_samples, seed + 1)
    d_rg, i_rg, d_gr, i_gr = _matches(r_pts, g_pts)  # one KD-tree query each way for every metric
    out: dict[str, float] = {"cd": _chamfer(d_rg, d_gr)}
    for key, tau in (("1", F_TAU), ("05", F_TAU_FINE)):
        p, r = _precision_recall(d_rg, d_gr, tau)
        out[f"f{key}"] = _f_from_pr(p, r)
        if key == "1":
            out["precision1"], out["recall1"] = 100.0 * p, 100.0 * r
    out["nc"] = _normal_consistency(r_nrm, g_nrm, i_rg, i_gr)
    out["emd"] = (
        earth_movers_distance(r_pts[:emd_samples], g_pts[:emd_samples]) if emd_samples > 0 else float("nan")
    )
    return out


# ----------------------------------------------------------------------------- image metrics


def _check_pair(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None) -> tuple[np.ndarray, ...]:
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"images must have the same shape, got {a.shape} and {b.shape}")
    if a.ndim < 2:
        raise ValueError(f"images must have at least 2 dimensions (H, W), got shape {a.shape}")
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        spatial = a.shape[: mask.ndim]
        if mask.shape != spatial:
            raise ValueError(f"mask shape {mask.shape} does not match image shape {a.shape}")
        if not mask.any():
            raise ValueError("mask selects no pixels")
    return a, b, mask


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None, max_value: float = 1.0) -> float:
    """Peak signal-to-noise ratio in dB, ``10 log10(max² / MSE)``.

    Args:
        a, b: images of the same shape, e.g. (H, W), (H, W, C) or (V, H, W, C).
        mask: optional boolean array matching the leading dimensions of the images (e.g. (H, W)
            or (V, H, W)); the MSE is taken over the selected pixels (all channels).
        max_value: peak value (1.0 for images in [0, 1], 255 for uint8).

    Returns:
        PSNR in dB; ``float('inf')`` when the images are identical on the selected pixels.

    Raises:
        ValueError: shapes differ or the mask selects nothing.
    """
    a, b, mask = _check_pair(a, b, mask)
    diff = (a - b) ** 2
    mse = float(diff[mask].mean()) if mask is not None else float(diff.mean())
    if mse == 0.0:
        return float("inf")
    return float(10.0 * np.log10(max_value**2 / mse))


SSIM_SIGMA = 1.5
SSIM_TRUNCATE = 3.5  # radius int(3.5 * 1.5 + 0.5) = 5: an 11×11 window
SSIM_K1, SSIM_K2 = 0.01, 0.03


def ssim_map(a: np.ndarray, b: np.ndarray, data_range: float = 1.0) -> np.ndarray:
    """Per-pixel SSIM with an 11×11 Gaussian window (σ = 1.5), per channel.

    Args:
        a, b: images of shape (H, W) or (H, W, C) with values in [0, ``data_range``].
        data_range: value range (1.0 for [0, 1]).

    Returns:
        Array of the images' shape; borders use reflected padding.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    sigma = (SSIM_SIGMA, SSIM_SIGMA) + (0.0,) * (a.ndim - 2)

    def filt(x: np.ndarray) -> np.ndarray:
        return gaussian_filter(x, sigma=sigma, truncate=SSIM_TRUNCATE, mode="reflect")

    c1 = (SSIM_K1 * data_range) ** 2
    c2 = (SSIM_K2 * data_range) ** 2
    mu_a, mu_b = filt(a), filt(b)
    var_a = filt(a * a) - mu_a**2
    var_b = filt(b * b) - mu_b**2
    cov = filt(a * b) - mu_a * mu_b
    num = (2.0 * mu_a * mu_b + c1) * (2.0 * cov + c2)
    den = (mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2)
    return num / den


def ssim(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Structural similarity (Wang et al. 2004), the standard Gaussian-window variant.

    11×11 Gaussian window with σ = 1.5, C1 = (0.01)², C2 = (0.03)², population (not sample)
    covariances, each channel separately; the result is the mean of the SSIM map over the mask
    (or the whole image) and the channels. Windows near the mask edge still see the pixels
    outside it, and image borders are reflected (``skimage`` crops a 5-pixel border instead).

    Args:
        a, b: images of shape (H, W) or (H, W, C) in [0, 1].
        mask: optional boolean (H, W).

    Returns:
        SSIM in [-1, 1]; exactly 1.0 for identical images.

    Raises:
        ValueError: shapes differ, images are not 2D/3D, or the mask selects nothing.
    """
    a, b, mask = _check_pair(a, b, mask)
    if a.ndim not in (2, 3):
        raise ValueError(f"ssim takes (H, W) or (H, W, C) images, got shape {a.shape}")
    smap = ssim_map(a, b)
    return float(smap[mask].mean()) if mask is not None else float(smap.mean())


def mask_iou(m1: np.ndarray, m2: np.ndarray) -> float:
    """Intersection over union of two boolean masks of the same shape (1.0 if both are empty)."""
    m1 = np.asarray(m1, dtype=bool)
    m2 = np.asarray(m2, dtype=bool)
    if m1.shape != m2.shape:
        raise ValueError(f"masks must have the same shape, got {m1.shape} and {m2.shape}")
    union = np.logical_or(m1, m2).sum()
    if union == 0:
        return 1.0
    return float(np.logical_and(m1, m2).sum() / union)
