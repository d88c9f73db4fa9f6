"""report.json and the printed report put the nearest-point baseline beside the texture's scores."""

from __future__ import annotations

import json

import pytest

from data_gen import write_example
from dhsp_lite.cli import _print_report
from dhsp_lite.config import load_preset
from dhsp_lite.pipeline import RunSettings, reconstruct

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_report_scores_the_texture_and_the_nearest_point_baseline(tmp_path, capsys) -> None:
    inp, gt = write_example(tmp_path / "example", shape="star", n_points=5000, seed=2)
    out = tmp_path / "run"
    report = reconstruct(inp, out, RunSettings(preset=load_preset("ci"), device="cpu", seed=0), gt_path=gt,
                         progress=False)  # fmt: skip
    tex, base = report["texture_metrics"], report["texture_baseline"]
    assert base["method"].startswith("nearest-point vertex colours")
    for scores in (tex, base):
        assert {"psnr", "ssim", "iou", "color_error"} <= set(scores)
        assert 0.0 < scores["color_error"] < 0.5 and scores["psnr"] > 5.0
    assert tex["iou"] == pytest.approx(base["iou"], abs=0.02)  # the same mesh: the same silhouettes
    assert json.loads((out / "report.json").read_text())["texture_baseline"] == pytest.approx(base)
    _print_report(report, out)
    printed = capsys.readouterr().out
    assert "colour error" in printed and "nearest-point vertex colours, same mesh" in printed
    assert f"{base['psnr']:.2f} dB" in printed
