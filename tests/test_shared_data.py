"""Where the optional shared meshes are looked for."""

from __future__ import annotations

from pathlib import Path

import pytest

from dhsp_lite.shared_data import DATA_ENV, SHARED_MESHES, data_dir, shared_file


def test_data_dir_follows_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv(DATA_ENV, str(tmp_path))
    assert data_dir() == tmp_path
    assert shared_file("kc_spot") is None  # an empty folder: nothing there, no error
    (tmp_path / "kc_spot").mkdir()
    (tmp_path / SHARED_MESHES["kc_spot"]).write_text("v 0 0 0\n")
    assert shared_file("kc_spot") == tmp_path / SHARED_MESHES["kc_spot"]
    with pytest.raises(ValueError, match="unknown shared file"):
        shared_file("teapot")


def test_default_is_beside_the_repository(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(DATA_ENV, raising=False)
    repo = Path(__file__).resolve().parents[1]
    assert data_dir() == repo.parent / "shared" / "data"
