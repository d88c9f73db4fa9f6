"""What the benchmark scores: ground-truth shapes, input conditions, and the sampled inputs.

Shapes are the procedural :data:`data_gen.SHAPES` and the real meshes of the shared data folder
(:func:`dhsp_lite.shared_data.data_dir`: ``$DHSP_DATA``, else ``../shared/data`` beside the
repository; missing ones are skipped). Conditions follow
``docs/EVALUATION.md`` (*Inputs*): clean 25k points, Gaussian position noise of 0.5 / 1 / 2 % of the
longest side (and the paper's heavier 5 / 10 %), 10 % colour noise, and 300 / 1k / 5k / 10k points.
"""

from __future__ import annotations

from dataclasses import dataclass

import trimesh

from data_gen import SHAPES, make_shape, sample_colored_points
from dhsp_lite.io import PointCloud, read_mesh
from dhsp_lite.shared_data import SHARED_MESHES, data_dir

#: The shared meshes the benchmark scores (the box is a sanity check only).
DATA_MESHES: dict[str, str] = {k: v for k, v in SHARED_MESHES.items() if k != "gltf_boxtextured"}


@dataclass(frozen=True)
class Condition:
    """One input condition.

    Attributes:
        name: key used in the results (``clean``, ``noise1``, ...).
        n_points: points sampled from the ground truth.
        noise: position noise σ as a fraction of the longest bounding-box side.
        color_noise: colour noise σ (colours in [0, 1]).
    """

    name: str
    n_points: int = 25000
    noise: float = 0.0
    color_noise: float = 0.0


CONDITIONS: dict[str, Condition] = {
    c.name: c
    for c in (
        Condition("clean"),
        Condition("noise05", noise=0.005),
        Condition("noise1", noise=0.01),
        Condition("noise2", noise=0.02),
        Condition("noise5", noise=0.05),
        Condition("noise10", noise=0.10),
        Condition("color3", color_noise=0.03),
        Condition("color5", color_noise=0.05),
        Condition("color10", color_noise=0.10),
        Condition("pts300", n_points=300),
        Condition("pts1k", n_points=1000),
        Condition("pts5k", n_points=5000),
        Condition("pts10k", n_points=10000),
        Condition("pts20k", n_points=20000),
    )
}

#: Conditions of the robustness tables and of the sparsity table / figure.
NOISE_CONDITIONS = ("clean", "noise05", "noise1", "noise2", "noise5", "noise10")
SPARSITY_CONDITIONS = ("pts300", "pts1k", "pts5k", "pts10k", "clean")


def available_shapes() -> list[str]:
    """All data_gen shapes, then the shared meshes whose files exist."""
    root = data_dir()
    return list(SHAPES) + [name for name, rel in DATA_MESHES.items() if (root / rel).exists()]


def load_gt(shape: str) -> trimesh.Trimesh:
    """The ground-truth mesh of ``shape`` (a data_gen shape or a shared mesh).

    Raises:
        ValueError: unknown shape, or a shared mesh whose file is missing.
    """
    if shape in SHAPES:
        return make_shape(shape)
    if shape not in DATA_MESHES:
        raise ValueError(f"unknown shape {shape!r}: choose from {', '.join(list(SHAPES) + list(DATA_MESHES))}")
    path = data_dir() / DATA_MESHES[shape]
    if not path.exists():
        raise ValueError(f"shared mesh {shape!r} is missing: {path} does not exist")
    return read_mesh(path)


def get_condition(name: str) -> Condition:
    """The condition called ``name``; ValueError for an unknown one."""
    if name not in CONDITIONS:
        raise ValueError(f"unknown condition {name!r}: choose from {', '.join(CONDITIONS)}")
    return CONDITIONS[name]


def same_points(name: str, max_points: int | None = None) -> list[str]:
    """The other conditions whose clouds have the same points as ``name``'s (they differ in colour only).

    :func:`make_input` draws the positions before the colour noise, from the same seed, so two
    conditions with the same point count (after ``max_points``) and position noise give the same
    points: ``color10`` has the points of ``clean``, and at a 5k-point preset ``clean`` those of
    ``pts5k``. The geometry stages read the points only, so these conditions share one mesh.

    Args:
        name: a condition name.
        max_points: the preset's point cap (``Preset.n_points``), or None for no cap.

    Returns:
        The names, in :data:`CONDITIONS` order, ``name`` itself left out.

    Raises:
        ValueError: unknown condition.
    """
    cond = get_condition(name)

    def count(c: Condition) -> int:
        return c.n_points if max_points is None else min(c.n_points, max_points)

    return [c.name for c in CONDITIONS.values()
            if c.name != name and count(c) == count(cond) and c.noise == cond.noise]


def make_input(gt: trimesh.Trimesh, condition: Condition, max_points: int | None = None, seed: int = 0) -> PointCloud:
    """Sample the input cloud of one case from the ground truth.

    Args:
        gt: the ground-truth mesh.
        condition: sizes and noise levels.
        max_points: cap on the number of points (the preset's ``n_points``, so that every method
            sees exactly the same points); None: no cap.
        seed: sampling seed.

    Returns:
        The cloud, colours None when the GT has none.
    """
    n = condition.n_points if max_points is None else min(condition.n_points, max_points)
    return sample_colored_points(gt, n, noise=condition.noise, color_noise=condition.color_noise, seed=seed)
