"""Printable marker sheets, template mapping files and the sheet renderer."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from shapeservo import synthetic as syn
from shapeservo.cli import main
from shapeservo.errors import ShapeServoError
from shapeservo.perception import ArucoMatcher
from shapeservo.printable import (
    MarkerSpec,
    load_marker_template,
    render_sheet,
    save_marker_template,
)


def test_sheet_puts_marker_k_on_particle_k(sheet, spec):
    img, layout = render_sheet(sheet, spec, 1500.0)
    res = ArucoMatcher(spec).match(img)
    assert res.n_seen == sheet.n
    expected = layout.texture_coords(sheet.rest[:, :2], 1500.0)
    err = np.linalg.norm(res.pixels - expected[res.ids], axis=1)
    assert np.max(err) < 0.2  # sharp (unblurred) edges: cornerSubPix is good to about 0.1 px


def test_flat_render_markers_project_to_particles(sheet, renderer, camera):
    shape = sheet.rest + np.array([0.0, 0.0, 0.5])
    img = renderer.render(shape)
    assert img.shape == (480, 640) and img.dtype == np.uint8
    res = ArucoMatcher(renderer.spec).match(img)
    assert res.n_seen == sheet.n
    err = np.linalg.norm(res.pixels - camera.project(shape)[res.ids], axis=1)
    assert np.median(err) < 0.15 and np.max(err) < 0.4


def test_back_side_shows_no_markers(sheet, renderer):
    flipped = sheet.rest * [-1.0, 1.0, 1.0] + [0.0, 0.0, 0.5]  # mirrored in x: the back faces the camera
    img = renderer.render(flipped)
    assert ArucoMatcher(renderer.spec).match(img).empty


def test_occluder_hides_markers_and_noise(sheet, renderer, camera):
    shape = syn.cylinder_bend(sheet.rest, 3.0, depth=0.5)
    px = camera.project(shape)
    box = np.array([[px[:, 0].min() - 20, 0], [px[:, 0].mean(), 0], [px[:, 0].mean(), 480], [px[:, 0].min() - 20, 480]])
    clean = renderer.render(shape)
    img = renderer.render(shape, occluders=[box], noise_sigma=3.0, rng=np.random.default_rng(0))
    visible = renderer.marker_visible(shape, [box])
    assert 20 < visible.sum() < 60
    res = ArucoMatcher(renderer.spec).match(img)
    assert set(res.ids.tolist()) <= set(np.flatnonzero(visible).tolist())
    assert res.n_seen >= 0.95 * visible.sum()
    diff = img.astype(float) - clean
    right = px[:, 0].mean() + 30
    assert 2.0 < np.std(diff[:, int(right) :]) < 4.0


def test_renderer_rejects_points_behind_camera(sheet, renderer):
    with pytest.raises(ShapeServoError):
        renderer.render(sheet.rest)


def test_make_template_cli(tmp_path, capsys):
    out = tmp_path / "a4"
    assert (
        main(
            [
                "make-template",
                "--rows",
                "8",
                "--cols",
                "10",
                "--width",
                "0.297",
                "--height",
                "0.21",
                "--dpi",
                "150",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    template, spec = load_marker_template(tmp_path / "a4.npz")
    assert template.n == 80 and spec.dictionary == "DICT_4X4_100"
    assert np.array_equal(spec.marker_ids, np.arange(80))
    side = json.loads((tmp_path / "a4.json").read_text())
    assert side["marker_size_m"] == pytest.approx(0.65 * 0.21 / 7)
    # PDF page at true scale: sheet = particle span + marker + 2 margins
    pad = spec.marker_size + 2 * max(spec.marker_size / 4, 0.003)
    pdf = (tmp_path / "a4.pdf").read_bytes()
    box = [float(v) for v in re.search(rb"/MediaBox \[ *([\d.]+) ([\d.]+) ([\d.]+) ([\d.]+)", pdf).groups()]
    assert box[2] / 72 * 0.0254 == pytest.approx(0.297 + pad, abs=2e-4)
    assert box[3] / 72 * 0.0254 == pytest.approx(0.21 + pad, abs=2e-4)
    import cv2

    png = cv2.imread(str(tmp_path / "a4.png"), cv2.IMREAD_GRAYSCALE)
    assert png.shape[1] == pytest.approx((0.297 + pad) * 150 / 0.0254, abs=1)
    assert ArucoMatcher(spec).match(png).n_seen == 80


def test_marker_file_must_match_template(tmp_path, sheet, spec):
    with pytest.raises(ShapeServoError, match="has 50 markers"):
        save_marker_template(tmp_path / "t.npz", sheet, MarkerSpec("DICT_4X4_50", 0.02, np.arange(80)))
    with pytest.raises(ShapeServoError, match="unknown ArUco dictionary"):
        save_marker_template(tmp_path / "t.npz", sheet, MarkerSpec("DICT_9X9_1", 0.02, np.arange(80)))
    save_marker_template(tmp_path / "t.npz", sheet, spec)
    side = json.loads((tmp_path / "t.json").read_text())
    side["dictionary"] = "DICT_4X4_50"
    (tmp_path / "t.json").write_text(json.dumps(side))
    with pytest.raises(ShapeServoError, match="do not fit DICT_4X4_50"):
        load_marker_template(tmp_path / "t.npz")
    del side["marker_size_m"]
    (tmp_path / "t.json").write_text(json.dumps(side))
    with pytest.raises(ShapeServoError, match="missing or malformed"):
        load_marker_template(tmp_path / "t.npz")
    (tmp_path / "t.json").unlink()
    with pytest.raises(ShapeServoError, match="no marker file"):
        load_marker_template(tmp_path / "t.npz")
