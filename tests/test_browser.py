"""The pythreejs viewer really draws the texture: JupyterLab + headless Chromium (WebGL via SwiftShader).

A notebook is written with one output, a :func:`dhsp_lite.viewing.viewer.view_mesh` of a plane whose
texture is four pure quadrants (red, green, blue, yellow), and the widget state embedded in its
metadata (``ipywidgets.embed.embed_data``), so no kernel has to run the cell. JupyterLab (served on
127.0.0.1 with a token, JavaScript from the installed lab extensions, nothing from a CDN) opens it
and restores the widgets; Chromium is driven over the DevTools protocol (``websocket-client``, a
Jupyter Server dependency) to wait for the WebGL canvas and screenshot it. The screenshot must
show the texture's colors. Skips when ``chromium`` is not installed (``.ci/browser-deps``).
"""

from __future__ import annotations

import base64
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import trimesh

CHROMIUM = shutil.which("chromium")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (.ci/browser-deps installs it): viewer check skipped"
)
websocket = pytest.importorskip("websocket")
nbformat = pytest.importorskip("nbformat")
pytest.importorskip("jupyterlab")
pytest.importorskip("pythreejs")

from PIL import Image  # noqa: E402

from dhsp_lite.export import textured_mesh  # noqa: E402

TOKEN = "dhsp-browser-test"
QUADRANTS = {"red": (255, 0, 0), "green": (0, 255, 0), "blue": (0, 0, 255), "yellow": (255, 255, 0)}
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--window-size=1100,900",
    "--remote-allow-origins=*",
    "--remote-debugging-port=0",
]


def _quadrant_plane(n: int = 8) -> trimesh.Trimesh:
    """A square in the x-z plane facing -y, uv = (x, z) + 0.5, textured with four color quadrants."""
    s = np.linspace(-0.5, 0.5, n + 1)
    x, z = np.meshgrid(s, s, indexing="xy")
    vertices = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], axis=1)
    idx = np.arange(x.size).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    uv = vertices[:, [0, 2]] + 0.5
    tex = np.zeros((64, 64, 3))
    (tl, tr, bl, br) = (np.asarray(c) / 255.0 for c in QUADRANTS.values())
    tex[:32, :32], tex[:32, 32:], tex[32:, :32], tex[32:, 32:] = tl, tr, bl, br  # row 0 = top (v = 1)
    n_v = len(vertices)
    return textured_mesh(vertices, faces, np.arange(n_v), faces, uv, tex)


def _write_notebook(path: Path, data_dir: Path) -> None:
    from ipywidgets.embed import embed_data
    from nbformat.sign import NotebookNotary

    from dhsp_lite.viewing.viewer import view_mesh

    view = view_mesh(_quadrant_plane(), width=420, height=420)
    data = embed_data(views=[view])
    output = nbformat.v4.new_output(
        "execute_result",
        data={"application/vnd.jupyter.widget-view+json": data["view_specs"][0], "text/plain": "VBox()"},
        execution_count=1,
    )
    cell = nbformat.v4.new_code_cell("view_mesh(plane)", outputs=[output], execution_count=1)
    nb = nbformat.v4.new_notebook(cells=[cell])
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.metadata["widgets"] = {"application/vnd.jupyter.widget-state+json": data["manager_state"]}
    # JupyterLab renders widget outputs of trusted notebooks only: sign it in the server's data dir.
    data_dir.mkdir(parents=True, exist_ok=True)
    NotebookNotary(data_dir=str(data_dir)).sign(nb)
    nbformat.write(nb, str(path))


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _wait_for(check, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(0.25)
    raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")


def _http_ok(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=2) as resp:
            return resp.status == 200
    except OSError:
        return False


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


class _DevTools:
    """Minimal Chrome DevTools protocol client over one page's websocket."""

    def __init__(self, ws_url: str) -> None:
        self.ws = websocket.create_connection(ws_url, timeout=30, suppress_origin=True)
        self.next_id = 0

    def call(self, method: str, **params) -> dict:
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg["result"]

    def evaluate(self, expression: str):
        return self.call("Runtime.evaluate", expression=expression, returnByValue=True)["result"].get("value")


CANVAS_JS = """JSON.stringify([...document.querySelectorAll('.jp-OutputArea-output canvas')].map(c => {
  const r = c.getBoundingClientRect(); return [r.x, r.y, r.width, r.height]; }))"""


def test_viewer_draws_the_texture_in_chromium(tmp_path: Path) -> None:
    nb_dir = tmp_path / "nb"
    nb_dir.mkdir()
    _write_notebook(nb_dir / "view.ipynb", tmp_path / "data")
    # JupyterLab settings: no news / update pop-ups over the page.
    settings = tmp_path / "settings" / "@jupyterlab" / "apputils-extension"
    settings.mkdir(parents=True)
    (settings / "notification.jupyterlab-settings").write_text(
        json.dumps({"fetchNews": "false", "checkForUpdates": False})
    )
    env = dict(
        os.environ,
        JUPYTER_CONFIG_DIR=str(tmp_path / "config"),
        JUPYTERLAB_SETTINGS_DIR=str(tmp_path / "settings"),
        JUPYTERLAB_WORKSPACES_DIR=str(tmp_path / "workspaces"),
        JUPYTER_RUNTIME_DIR=str(tmp_path / "runtime"),
        JUPYTER_DATA_DIR=str(tmp_path / "data"),
    )
    port = _free_port()
    lab_log = open(tmp_path / "lab.log", "wb")  # noqa: SIM115 (closed below)
    lab = subprocess.Popen(
        [
            sys.executable, "-m", "jupyterlab", "--no-browser", "--allow-root", "--ip=127.0.0.1",
            f"--port={port}", f"--IdentityProvider.token={TOKEN}", f"--ServerApp.root_dir={nb_dir}",
            "--LabApp.news_url=None", "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate",
        ],
        env=env, stdout=lab_log, stderr=subprocess.STDOUT, start_new_session=True,
    )  # fmt: skip
    profile = tmp_path / "chromium-profile"
    browser = subprocess.Popen(
        [CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    base = f"http://127.0.0.1:{port}"
    try:
        _wait_for(lambda: _http_ok(f"{base}/api/status?token={TOKEN}"), 45, "JupyterLab to start")
        active = profile / "DevToolsActivePort"
        dt_port = int(_wait_for(lambda: active.exists() and active.read_text().split(), 20, "Chromium")[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{dt_port}/json/list", timeout=5) as resp:
            page = next(t for t in json.load(resp) if t["type"] == "page")
        dev = _DevTools(page["webSocketDebuggerUrl"])
        dev.call("Page.navigate", url=f"{base}/lab/tree/view.ipynb?token={TOKEN}&reset")

        def canvas_rect():
            rects = json.loads(dev.evaluate(CANVAS_JS) or "[]")
            return next((r for r in rects if r[2] > 100 and r[3] > 100), None)

        try:
            x, y, w, h = _wait_for(canvas_rect, 60, "the widget's WebGL canvas")
        except TimeoutError as err:
            (tmp_path / "timeout.png").write_bytes(
                base64.b64decode(dev.call("Page.captureScreenshot")["data"])
            )
            text = dev.evaluate(
                "document.querySelector('.jp-OutputArea') ? "
                "document.querySelector('.jp-OutputArea').innerText : 'no output area'"
            )
            raise AssertionError(
                f"{err}; output area says {text!r} (see {tmp_path / 'timeout.png'})"
            ) from err
        time.sleep(2.0)  # let three.js draw a few frames
        shot = dev.call("Page.captureScreenshot", format="png")
        dev.ws.close()
        # Best effort: stop the kernel JupyterLab started, then the server.
        request = urllib.request.Request(f"{base}/api/shutdown?token={TOKEN}", method="POST")
        try:
            urllib.request.urlopen(request, timeout=10).close()
            lab.wait(15)
        except (OSError, subprocess.TimeoutExpired):
            pass
    finally:
        _stop(browser)
        _stop(lab)
        lab_log.close()

    page_png = tmp_path / "page.png"
    page_png.write_bytes(base64.b64decode(shot["data"]))
    full = np.asarray(Image.open(io.BytesIO(page_png.read_bytes())).convert("RGB"), dtype=np.int64)
    canvas = full[int(y) + 2 : int(y + h) - 2, int(x) + 2 : int(x + w) - 2]
    assert canvas.shape[0] > 90 and canvas.shape[1] > 90, f"canvas crop {canvas.shape} (see {page_png})"
    r, g, b = canvas[..., 0], canvas[..., 1], canvas[..., 2]
    # Lambert shading scales the colors but keeps a zero channel at zero (white lights, no specular).
    masks = {
        "red": (r > 90) & (g < 40) & (b < 40),
        "green": (g > 90) & (r < 40) & (b < 40),
        "blue": (b > 90) & (r < 40) & (g < 40),
        "yellow": (r > 90) & (g > 90) & (b < 40),
    }
    share = {k: float(m.mean()) for k, m in masks.items()}
    background = float(np.mean(np.all(np.abs(canvas - [244, 244, 246]) < 6, axis=2)))
    # The plane covers ~40 % of the view (measured: 4-12 % per quadrant, background 0.58).
    assert all(s > 0.02 for s in share.values()), f"texture colors in the canvas: {share} (see {page_png})"
    assert 0.05 < background < 0.95, f"background share {background:.2f}: blank canvas? (see {page_png})"
    # The quadrants sit where the texture puts them: red (u < 0.5, v > 0.5) left of green, above blue.
    centre = {k: np.argwhere(m).mean(axis=0) for k, m in masks.items()}  # (row, col)
    assert centre["red"][1] < centre["green"][1] and centre["red"][0] < centre["blue"][0], centre
