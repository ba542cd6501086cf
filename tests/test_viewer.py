"""``priorpose view``: the page data of a report, and the page itself in headless Chromium."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from priorpose.cli import main
from priorpose.core import ObjectPose
from priorpose.eval import EvalRecord, write_results
from priorpose.geometry.rotations import rotation_about_axis
from priorpose.viz.view_data import ObjectView, read_view_data, write_view_data
from priorpose.viz.viewer import load_view, write_view


def _cloud(pose: ObjectPose, n: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, 3)`` points filling ``pose``'s box, camera frame."""
    local = rng.uniform(-0.5, 0.5, (n, 3)) * pose.size
    return (local @ pose.rotation.T + pose.translation).astype(np.float32)


def _report(root: Path) -> Path:
    """A report folder (results/, view.npz, metrics.json: exact IoU) with one object per
    failure kind.

    Image ``00000/0000``: a mug 2° and 1 cm off (no failure), a laptop turned half a turn
    about y (missed, flipped: its box is the same, so it matches at exact IoU 0.1), a bowl 1.5x too
    large (wrong size), a can 40 cm off (its prediction matches nothing: unmatched, missed).
    Image ``00000/0001``: a camera, exact.
    """
    rng = np.random.default_rng(0)
    Ry = lambda deg: rotation_about_axis("y", np.radians(deg))  # noqa: E731
    gts = {
        "00000/0000": [
            ObjectPose("mug", Ry(30), [-0.2, 0.0, 0.8], [0.12, 0.10, 0.09]),
            ObjectPose("laptop", Ry(-20), [0.05, 0.05, 0.9], [0.30, 0.22, 0.25]),
            ObjectPose("bowl", np.eye(3), [0.25, 0.05, 0.85], [0.16, 0.07, 0.16]),
            ObjectPose("can", np.eye(3), [0.0, -0.12, 0.7], [0.07, 0.12, 0.07]),
        ],
        "00000/0001": [ObjectPose("camera", Ry(10), [0.0, 0.0, 0.7], [0.12, 0.09, 0.1])],
    }
    preds = {
        "00000/0000": [
            gts["00000/0000"][0].replace(rotation=Ry(32), translation=np.array([-0.19, 0, 0.8])),
            gts["00000/0000"][1].replace(rotation=Ry(160)),
            gts["00000/0000"][2].replace(size=gts["00000/0000"][2].size * 1.5),
            gts["00000/0000"][3].replace(translation=np.array([0.4, -0.12, 0.7])),
        ],
        "00000/0001": [gts["00000/0001"][0].replace(score=0.8)],
    }
    records, views = [], []
    for image_id, gt in gts.items():
        records.append(EvalRecord.from_poses(image_id, gt, preds[image_id]))
        for k, (g, p) in enumerate(zip(gt, preds[image_id])):
            views.append(ObjectView(image_id, k, k, _cloud(g, 200, rng), _cloud(p, 150, rng),
                                    "reconstruction"))
    out = root / "report"
    write_results(records, out / "results")
    write_view_data(out / "view.npz", views)
    (out / "metrics.json").write_text(json.dumps({"iou_variant": "exact"}))
    return out


def _row(page, category):
    (i,) = [i for i, r in enumerate(page.data["rows"]) if r["category"] == category]
    return i, page.data["rows"][i]


def test_view_data_round_trip(tmp_path):
    pts = np.random.default_rng(1).normal(0, 0.1, (40, 3)).astype(np.float32) + [0, 0, 1]
    views = [ObjectView("a/0", 0, 2, pts, pts[:5], "prior"),
             ObjectView("a/1", 3, -1, pts[:7], np.zeros((0, 3), np.float32), "")]
    back = read_view_data(write_view_data(tmp_path / "v.npz", views))
    assert set(back) == {("a/0", 0), ("a/1", 3)}
    v = back[("a/0", 0)]
    assert v.gt_index == 2 and v.shape_source == "prior" and v.shape.shape == (5, 3)
    np.testing.assert_allclose(v.points, pts, atol=1e-3)  # float16: < 1 mm at 1 m
    assert back[("a/1", 3)].shape.shape == (0, 3)


def test_rows_carry_the_failure_labels(tmp_path):
    report = _report(tmp_path)
    page = load_view(report)
    d = page.data
    assert d["kind"] == "eval" and d["iou_variant"] == "exact" and d["has_points"]
    assert page.n_frames == 2 and page.n_rows == 5  # the can's FP and missed GT: one row
    expected = {"mug": ("matched", []), "laptop": ("matched", ["missed", "flipped"]),
                "bowl": ("matched", ["wrong_size"]), "can": ("unmatched", ["missed"]),
                "camera": ("matched", [])}
    for cat, (status, failures) in expected.items():
        _, r = _row(page, cat)
        assert (r["status"], r["failures"]) == (status, failures), cat
        assert r["gt"] is not None and r["pred"] is not None and r["points"] and r["shape"]
    assert _row(page, "laptop")[1]["rot"] == pytest.approx(180.0, abs=1e-6)
    assert _row(page, "mug")[1]["rot"] == pytest.approx(2.0, abs=1e-6)
    assert _row(page, "can")[1]["cm"] == pytest.approx(40.0, abs=1e-6)
    assert _row(page, "bowl")[1]["size"] == pytest.approx(50.0, abs=1e-6)
    # plot coordinates are (x, z, -y) of the camera frame
    assert _row(page, "can")[1]["gt"]["center"] == pytest.approx([0.0, 0.7, 0.12])
    # the report's IoU variant decides the matching: the official quirk depends on the order of
    # the corners, so the turned laptop matches nothing there (and is shown paired with its GT)
    (report / "metrics.json").write_text(json.dumps({"iou_variant": "official"}))
    _, r = _row(load_view(report), "laptop")
    assert (r["status"], r["failures"]) == ("unmatched", ["missed", "flipped"])
    assert r["iou"] is not None and r["iou"] <= 0.1


def test_view_of_a_folder_without_results_is_an_error(tmp_path, capsys):
    assert main(["view", str(tmp_path), "--out", str(tmp_path / "v.html")]) == 1
    assert "neither poses.json" in capsys.readouterr().err


def test_eval_writes_view_points_and_view_reads_them(tmp_path, capsys):
    from test_data_helpers import patch_scene

    from priorpose.data import nocs_format as nf

    nf.write_frame(tmp_path / "data" / "test", "00000/0000", patch_scene(seed=0))
    report = tmp_path / "report"
    assert main(["eval", "--data", str(tmp_path / "data"), "--config", "priorpose",
                 "--view-points", "64", "--out", str(report)]) == 0
    views = read_view_data(report / "view.npz")
    assert len(views) == 2 and all(len(v.points) == 64 for v in views.values())
    assert {v.gt_index for v in views.values()} == {0, 1}
    assert all(v.shape_source in ("reconstruction", "prior") and len(v.shape) == 64
               for v in views.values())
    html = tmp_path / "view.html"
    assert main(["view", str(report), "--out", str(html), "--points", "32"]) == 0
    page = load_view(report, points=32)
    assert {r["category"] for r in page.data["rows"]} == {"mug", "bowl"}
    assert all(len(r["points"]) == len(r["shape"]) == 4 * 32 * 6 // 3 for r in page.data["rows"])
    assert _external_resources(html.read_text()) == []  # self-contained: works offline


def _external_resources(text: str) -> list[str]:
    """The src/href attributes of the page's tags (script contents are not tags)."""
    from html.parser import HTMLParser

    found: list[str] = []

    class Parser(HTMLParser):
        def handle_starttag(self, tag, attrs):
            found.extend(f"{tag} {k}={v}" for k, v in attrs if k in ("src", "href"))

    Parser().feed(text)
    return found


# ----------------------------------------------------------------------------- in a browser
def test_page_in_headless_chromium(tmp_path):
    from chromium_cdp import Chromium, find_chromium

    binary = find_chromium()
    if binary is None:
        pytest.skip("no chromium binary: install the Debian package `chromium` (make test "
                    "does when run as root) or set PRIORPOSE_CHROMIUM")
    pytest.importorskip("websocket", reason="websocket-client is a test dependency")
    from PIL import Image

    html, page = write_view(_report(tmp_path), tmp_path / "view.html")
    laptop, _ = _row(page, "laptop")
    camera, _ = _row(page, "camera")
    with Chromium(binary) as b:
        b.navigate(html.resolve().as_uri())
        b.wait_for("window.priorposeView && window.priorposeView.ready")
        state = b.evaluate("JSON.stringify(window.priorposeView)")
        state = json.loads(state)
        # sorted by rotation error, largest first: the flipped laptop
        assert state["visible"][0] == laptop and state["selected"] == laptop
        assert len(state["visible"]) == 5

        # the screenshot shows a 3D view: the plot area is far from uniform
        rect = b.evaluate("(() => { const r = document.getElementById('plot')"
                          ".getBoundingClientRect(); return [r.left, r.top, r.right, r.bottom]; })()")
        b.painted()
        shot0 = np.asarray(Image.open(io.BytesIO(b.screenshot())).convert("RGB")).astype(int)
        x0, y0, x1, y1 = (int(v) for v in rect)
        view = shot0[y0 + 40:y1 - 5, x0 + 5:x1 - 5]
        bg = np.array([0x11, 0x13, 0x18])
        drawn = np.abs(view - bg).sum(-1) > 60
        assert drawn.mean() > 0.01, f"the 3D view is blank ({drawn.mean():.4f} drawn)"
        cols = {c: np.array([int(h[i:i + 2], 16) for i in (1, 3, 5)])
                for c, h in page.data["categories"].items()}
        near = lambda c: (np.abs(view - cols[c]).sum(-1) < 40).sum()  # noqa: E731
        assert near("laptop") > 50  # the highlighted laptop is drawn in its colour

        # a real mouse click on the mug's row selects and highlights the mug
        mug, _ = _row(page, "mug")
        cx, cy = b.evaluate(f"(() => {{ const r = document.querySelector('tr[data-row=\"{mug}\"]')"
                            ".getBoundingClientRect(); return [(r.left + r.right) / 2, "
                            "(r.top + r.bottom) / 2]; })()")
        b.click(cx, cy)
        b.wait_for(f"window.priorposeView.ready && window.priorposeView.selected === {mug}")
        widths = b.evaluate("document.getElementById('plot').data.filter(t => t.mode === 'lines')"
                            ".map(t => [t.meta.row, t.line.width, t.opacity])")
        assert {w for r, w, _ in widths if r == mug} == {9}
        assert {w for r, w, _ in widths if r != mug} == {3}
        assert {o for r, _, o in widths if r != mug} == {0.3}
        assert b.evaluate("document.querySelector('tr.selected').getAttribute('data-row')") == str(mug)
        assert b.evaluate("document.getElementById('plot').getAttribute('data-selected')") == str(mug)
        b.painted()
        shot1 = np.asarray(Image.open(io.BytesIO(b.screenshot())).convert("RGB")).astype(int)
        assert np.abs(shot1 - shot0).mean() > 0.5  # the view changed

        # the failure filter keeps the flipped laptop only; the category filter switches image
        b.evaluate("(() => { const s = document.getElementById('filter-failure'); "
                   "s.value = 'flipped'; s.dispatchEvent(new Event('change')); })()")
        b.wait_for("window.priorposeView.ready")
        assert b.evaluate("window.priorposeView.visible") == [laptop]
        assert b.evaluate("document.querySelectorAll('#objects tbody tr').length") == 1
        b.evaluate("(() => { const f = document.getElementById('filter-failure'); f.value = ''; "
                   "const s = document.getElementById('filter-category'); s.value = 'camera'; "
                   "s.dispatchEvent(new Event('change')); })()")
        b.wait_for(f"window.priorposeView.ready && window.priorposeView.selected === {camera}")
        assert b.evaluate("window.priorposeView.frame") == 1
        assert "00000/0001" in b.evaluate("document.getElementById('plot').layout.title.text")

        # sorting by a header click: translation error, largest first
        b.evaluate("(() => { const s = document.getElementById('filter-category'); s.value = ''; "
                   "s.dispatchEvent(new Event('change')); "
                   "document.querySelector('th[data-key=\"cm\"]').click(); })()")
        order = b.evaluate("window.priorposeView.visible")
        cms = [page.data["rows"][i]["cm"] for i in order]
        assert cms == sorted(cms, reverse=True) and cms[0] == pytest.approx(40.0)
        assert b.console_errors() == []
