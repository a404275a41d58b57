"""Real Foxglove-protocol viewers against tissue-foxglove on a live graph: Foxglove Studio 1.48 (the
npm web bundle of @foxglove/studio-base, which offers only the subprotocol
foxglove.websocket.v1) in headless Chromium with the shipped layout, the protocol's own npm client
(@foxglove/ws-protocol 0.8.0, the same name), and a client offering only foxglove.sdk.v1.

What they need is installed by scripts/setup_browser.sh (Debian's chromium, node, the npm packages
pinned in tests/browser/package-lock.json); a test that finds them missing fails, it does not
skip. The app's screenshot goes to the test's tmp dir, and with TISSUE_FOXGLOVE_VIEW=PATH also to
PATH (docs/foxglove.md: `TISSUE_FOXGLOVE_VIEW=docs/foxglove_view.png`)."""
from __future__ import annotations

import pytest

import base64
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
from PIL import Image
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2

from conftest import REPO
from test_foxglove_bridge import TOPICS, connect, live  # noqa: F401  (live: the graph fixture)

from tissue_contract.codecs import decode_mesh
from tissue_contract.grid import COLS, ROWS
from tissue_foxglove.relay import LEGACY_SUBPROTOCOL, SDK_SUBPROTOCOL
from tissue_foxglove.wsclient import Decoder, MessageData

pytestmark = pytest.mark.graph
"""Starts node processes or studies: the graph tier (tests/conftest.py)."""


BROWSER = REPO / "tests" / "browser"
CHROMIUM = os.environ.get("CHROMIUM", "/usr/bin/chromium")
ESTIMATE = "/tissue/mesh_estimate"
SHEET_LEVEL = 215
"""A pixel whose darkest channel is below this is drawn (the 3D panel's background is white, its
grid lines #e0e0e0 = 224, the true mesh's grey markers about 194)."""
SATURATION = 40
"""... as is a coloured one (max - min channel): the estimate's colour map, the observations."""
MARGIN = 0.02
"""The least share of the panel's smaller side between the sheet's drawing and each edge."""


def node_tools() -> str:
    """The node executable; fails (names what is missing and how to install it) otherwise."""
    node = shutil.which("node")
    missing = [what for what, there in (
        ("node", node is not None), (f"chromium ({CHROMIUM})", Path(CHROMIUM).exists()),
        ("the npm packages (tests/browser/node_modules)",
         (BROWSER / "node_modules" / "@foxglove" / "studio-base" / "assets" / "index.js").exists()
         and (BROWSER / "node_modules" / "puppeteer-core").exists()
         and (BROWSER / "node_modules" / "@foxglove" / "ws-protocol").exists()))
        if not there]
    assert not missing, f"missing {', '.join(missing)}: run `bash scripts/setup_browser.sh`"
    assert node is not None
    return node


def run_node(script: str, *args: str, timeout: float) -> tuple[int, dict]:
    proc = subprocess.run([node_tools(), str(BROWSER / script), *args], capture_output=True,
                          text=True, timeout=timeout, env={**os.environ, "CHROMIUM": CHROMIUM})
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    assert lines, f"{script} printed no result (status {proc.returncode}):\n{proc.stderr[-3000:]}"
    return proc.returncode, json.loads(lines[-1])


def drawn_margins(png: Path) -> tuple[int, int, int, int, int]:
    """Pixels from the drawing's bounding box to the left, top, right and bottom edges of the
    image, and the number of drawn pixels (see SHEET_LEVEL, SATURATION)."""
    rgb = np.asarray(Image.open(png).convert("RGB")).astype(np.int16)
    low, high = rgb.min(axis=2), rgb.max(axis=2)
    drawn = (low < SHEET_LEVEL) | (high - low > SATURATION)
    ys, xs = np.nonzero(drawn)
    if not len(xs):
        return 0, 0, 0, 0, 0
    height, width = drawn.shape
    return (int(xs.min()), int(ys.min()), int(width - 1 - xs.max()), int(height - 1 - ys.max()),
            int(drawn.sum()))


def assert_whole_and_inside(png: Path) -> None:
    width, height = Image.open(png).size
    *margins, count = drawn_margins(png)
    least = max(8, round(MARGIN * min(width, height)))
    assert count > 0.01 * width * height, f"little drawn in {png}: {count} pixels"
    assert min(margins) >= least, (f"the sheet's drawing touches or nears an edge of the 3D panel "
                                   f"({width}x{height}): margins left, top, right, bottom "
                                   f"{margins} px, at least {least} wanted ({png})")
    left, top, right, bottom = margins
    # The drawing spans a good part of the panel: it is the sheet, not a speck in a corner.
    assert width - left - right > 0.3 * width and height - top - bottom > 0.3 * height, margins


def test_the_pixel_check_tells_a_cut_sheet_from_a_whole_one(tmp_path):
    panel = np.full((300, 400, 3), 255, np.uint8)
    panel[::20, :] = 224  # the grid layer's lines do not count
    panel[:, ::20] = 224
    whole, cut = panel.copy(), panel.copy()
    whole[60:240, 100:300] = (158, 158, 158)
    whole[100:110, 150:160] = (255, 140, 0)
    cut[60:240, 0:200] = (158, 158, 158)  # runs off the left edge
    Image.fromarray(whole).save(tmp_path / "whole.png")
    Image.fromarray(cut).save(tmp_path / "cut.png")
    assert drawn_margins(tmp_path / "whole.png") == (100, 60, 100, 60, 180 * 200)
    assert_whole_and_inside(tmp_path / "whole.png")
    try:
        assert_whole_and_inside(tmp_path / "cut.png")
    except AssertionError as err:
        assert "touches or nears an edge" in str(err)
    else:
        raise AssertionError("a sheet cut at the edge passed")


def assert_a_mesh_estimate(channel: dict, payload: bytes) -> None:
    """The payload decodes with the channel's advertised schema (as a viewer decodes it) and is a
    whole mesh (as the nodes decode it)."""
    assert channel["topic"] == ESTIMATE and channel["schemaName"] == "sensor_msgs/msg/PointCloud2"
    cloud = Decoder(channel).decode(payload)
    assert (cloud.height, cloud.width) == (ROWS, COLS)
    assert decode_mesh(deserialize_message(payload, PointCloud2)).shape == (ROWS, COLS, 2)


def test_a_client_offering_only_foxglove_sdk_v1_decodes_a_mesh_estimate(live):  # noqa: F811
    viewer = connect(live.url, subprotocols=(SDK_SUBPROTOCOL,))
    try:
        assert viewer.subprotocol == SDK_SUBPROTOCOL
        channel = viewer.channel_by_topic(ESTIMATE)
        viewer.subscribe([channel["id"]])
        got: list[MessageData] = []
        viewer.wait_for(lambda: bool(got), 60, "a mesh estimate", on_data=got.append)
        assert_a_mesh_estimate(channel, got[0].payload)
    finally:
        viewer.close()


def test_the_ws_protocol_npm_client_decodes_a_mesh_estimate(live):  # noqa: F811
    status, result = run_node("wsprotocol.mjs", live.url, ESTIMATE, "90", timeout=150)
    assert status == 0, json.dumps(result)
    assert result["offered"] == [LEGACY_SUBPROTOCOL]
    assert result["protocol"] == LEGACY_SUBPROTOCOL
    assert_a_mesh_estimate(result["channel"], base64.b64decode(result["payload"]))


def test_foxglove_studio_in_a_browser_connects_and_shows_the_whole_sheet(live, tmp_path):  # noqa: F811
    out = tmp_path / "view"
    status, result = run_node(
        "view.mjs", "--ws", live.url, "--layout", str(REPO / "docs" / "foxglove_layout.json"),
        "--out", str(out), "--estimates", "5", "--timeout", "180", timeout=540)
    assert status == 0, json.dumps(result)
    # Studio offers the protocol's original name only, and the bridge takes it.
    assert result["offered"] == [LEGACY_SUBPROTOCOL]
    assert result["protocol"] == LEGACY_SUBPROTOCOL
    # Connected at the end (Studio gives a connection attempt 10 s, then tries anew: on a loaded
    # machine the first may time out).
    assert result["connected"] and not result["connectionFailed"], result
    assert TOPICS <= set(result["topics"])  # advertised to the app
    assert TOPICS <= set(result["listed"])  # and listed in its sidebar
    assert result["frames"].get(ESTIMATE, 0) >= 5, result["frames"]
    # The layout's panels asked for their topics (the 3D panel's, the plot's, the raw view's).
    assert {ESTIMATE, "/tissue/markers", "/tissue/pull_command",
            "/tissue/estimate_diagnostics"} <= set(result["frames"]), result["frames"]
    assert_whole_and_inside(out / "panel3d.png")
    if target := os.environ.get("TISSUE_FOXGLOVE_VIEW"):
        shutil.copyfile(out / "page.png", REPO / target)
