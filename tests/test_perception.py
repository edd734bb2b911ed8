"""ArUco and KLT matching on rendered frames, `shapeservo track` end to end, templates from photos."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
from shapeservo import ShapeTracker
from shapeservo import synthetic as syn
from shapeservo.cli import main
from shapeservo.errors import InputError, ShapeServoError
from shapeservo.perception import (
    ArucoMatcher,
    KltMatcher,
    MatchResult,
    open_source,
    opencv_quiet,
    read_gray,
    template_from_photo,
    track_frames,
)
from shapeservo.printable import MarkerSpec, marker_bits, save_marker_template

FRAMES = 100


def _sequence(rest: np.ndarray) -> np.ndarray:
    """100 frames: the sheet bends from flat to 5 1/m while it turns +-8.6 deg about y and slides 2 cm."""
    shapes = []
    for i, k in enumerate(np.linspace(0.0, 5.0, FRAMES)):
        s = syn.cylinder_bend(rest, k, depth=0.5)
        a = 0.15 * np.sin(2 * np.pi * i / FRAMES)
        R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        c = np.array([0.0, 0.0, 0.5])
        shapes.append((s - c) @ R.T + c + [0.02 * np.sin(2 * np.pi * i / FRAMES), 0, 0])
    return np.stack(shapes)


@pytest.fixture(scope="module")
def sequence(sheet, renderer):
    shapes = _sequence(sheet.rest)
    rng = np.random.default_rng(1)
    images = [renderer.render(s, noise_sigma=2.0, rng=rng) for s in shapes]
    return shapes, images


def test_aruco_detection_rate_and_centre_error(sequence, spec, camera, renderer):
    shapes, images = sequence
    m = ArucoMatcher(spec)
    seen = total = 0
    errors = []
    for s, img in zip(shapes[::5], images[::5], strict=True):
        res = m.match(img)
        visible = renderer.marker_visible(s)
        assert set(res.ids.tolist()) <= set(np.flatnonzero(visible).tolist())  # no false id
        seen += res.n_seen
        total += int(visible.sum())
        errors.append(np.linalg.norm(res.pixels - camera.project(s)[res.ids], axis=1))
        assert res.n_seen == len(res.pixels) and not res.empty
    err = np.concatenate(errors)
    assert seen >= 0.95 * total  # measured: 98 %
    assert np.median(err) <= 0.5  # measured: about 0.15 px
    assert np.percentile(err, 95) <= 1.0


def test_empty_frame_is_valid_and_flagged(spec):
    res = ArucoMatcher(spec).match(np.full((480, 640), 128, np.uint8))
    assert res.empty and res.n_seen == 0 and res.pixels.shape == (0, 2) and res.warnings


def _canvas_with(ids: list[int], dictionary: str) -> np.ndarray:
    img = np.full((200, 100 + 90 * len(ids)), 255, np.uint8)
    for j, i in enumerate(ids):
        m = cv2.resize(marker_bits(dictionary, i), (60, 60), interpolation=cv2.INTER_NEAREST)
        img[70:130, 50 + 90 * j : 110 + 90 * j] = m
    return img


def test_unknown_and_duplicate_ids_are_dropped_with_a_warning(spec):
    m = ArucoMatcher(MarkerSpec(spec.dictionary, spec.marker_size, np.arange(10)))  # a 10-particle template
    res = m.match(_canvas_with([3, 3, 5, 42], spec.dictionary))
    assert res.ids.tolist() == [5]
    text = " ".join(res.warnings)
    assert "42" in text and "seen twice" in text


@pytest.mark.parametrize("bad", [None, np.zeros((0, 0), np.uint8), np.zeros((4, 4, 4, 4)), np.zeros((3, 3), np.uint8)])
def test_bad_frames_raise(spec, bad):
    with pytest.raises(ShapeServoError):
        ArucoMatcher(spec).match(bad)


def test_klt_drift_over_100_frames(sequence, spec, camera):
    shapes, images = sequence
    klt = KltMatcher(ArucoMatcher(spec), reseed_fraction=0.0)  # detection on the first frame only
    final = None
    for img in images:
        final = klt.match(img)
    assert klt.detections == 1
    assert final.n_seen >= 76 and not final.detected.any()
    drift = np.linalg.norm(final.pixels - camera.project(shapes[-1])[final.ids], axis=1)
    assert np.median(drift) <= 1.0  # measured: about 0.3 px


def test_klt_reseeds_lost_points(sequence, spec, camera):
    _, images = sequence
    klt = KltMatcher(ArucoMatcher(spec))
    first = klt.match(images[0])
    occluded = images[1].copy()
    occluded[:, :320] = 40
    mid = klt.match(occluded)
    assert mid.n_seen < 0.7 * first.n_seen  # the left half is lost ...
    back = klt.match(images[2])
    assert back.n_seen >= first.n_seen - 2 and back.detected.sum() > 0  # ... and re-seeded from detections
    assert klt.detections >= 2


def test_track_command_on_rendered_sequence(tmp_path, sheet, spec, camera, sequence, capsys):
    shapes, images = sequence
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, img in enumerate(images):
        cv2.imwrite(str(folder / f"f{i:04d}.png"), img)
    save_marker_template(tmp_path / "sheet.npz", sheet, spec)
    camera.save(tmp_path / "camera.yaml")
    out = tmp_path / "shapes.npz"
    code = main(
        [
            "track",
            str(folder),
            "--template",
            str(tmp_path / "sheet.npz"),
            "--camera",
            str(tmp_path / "camera.yaml"),
            "--out",
            str(out),
            "--overlay",
            str(tmp_path / "o.mp4"),
            "-q",
        ]
    )
    assert code == 0
    with np.load(out) as data:
        tracked, ok, n_seen = data["shapes"], data["ok"], data["n_seen"]
    assert tracked.shape == shapes.shape and ok.all() and n_seen.min() >= 70
    rmse = np.array([syn.rmse(a, b) for a, b in zip(tracked, shapes, strict=True)])
    assert rmse.max() <= 3e-3  # measured: max about 1.4 mm, median 0.55 mm
    assert (tmp_path / "o.mp4").stat().st_size > 10_000
    cap = cv2.VideoCapture(str(tmp_path / "o.mp4"))
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == FRAMES


def test_bad_frames_are_flagged_not_fatal(tmp_path, sheet, spec, camera, sequence):
    _, images = sequence
    frames = [
        ("a", images[0]),
        ("b", None),
        ("c", np.full((480, 640), 90, np.uint8)),
        ("d", np.zeros((10, 10), np.uint8)),
        ("e", images[1]),
    ]
    run = track_frames(iter(frames), sheet, camera, ArucoMatcher(spec))
    # c: no marker, so nothing holds the shape: lost (it was "tracked", the previous shape kept as ok)
    assert run.ok.tolist() == [True, False, False, False, True]
    assert run.lost.tolist() == [False, False, True, False, False]
    assert run.flags[1] and run.flags[3] and not run.flags[0]
    assert "tracking lost: 0 matches and no known particle" in run.flags[2]
    assert run.n_seen[2] == 0
    assert np.array_equal(run.shapes[2], run.shapes[0]) and np.isnan(run.reprojection_rms_px[1])
    out = run.save(tmp_path / "run.npz")
    with np.load(out) as saved:
        assert saved["ok"].tolist() == run.ok.tolist() and list(saved["names"]) == list("abcde")
        assert saved["lost"].tolist() == run.lost.tolist()
    with pytest.raises(ShapeServoError, match="pass --overwrite"):  # nothing overwritten unasked
        run.save(out)
    run.save(out, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.npz"]  # no temporary left behind


def test_a_frame_whose_matches_the_shape_cannot_explain_is_lost_and_the_next_starts_again(
    sheet, spec, camera, sequence
) -> None:
    # `track` wrote such frames as tracked ("0 flagged"): its loop never looked at TrackResult.lost
    _, images = sequence
    aruco = ArucoMatcher(spec)

    class Swapped:  # frame 2: the matches' pixels shuffled (wrong ids)
        calls = 0

        def match(self, gray: np.ndarray) -> MatchResult:
            m = aruco.match(gray)
            self.calls += 1
            if self.calls != 3:
                return m
            return replace(m, pixels=np.random.default_rng(0).permutation(m.pixels))

    run = track_frames(iter(enumerate(images[:5])), sheet, camera, Swapped())  # type: ignore[arg-type]
    assert run.ok.tolist() == [True, True, False, True, True]
    assert run.lost.tolist() == [False, False, True, False, False]
    assert run.flags[2].startswith("tracking lost: ") and "px > 40 px" in run.flags[2], run.flags[2]
    assert run.reprojection_rms_px[2] > 40.0 and np.nanmax(np.delete(run.reprojection_rms_px, 2)) < 5.0
    assert np.array_equal(run.shapes[2], run.shapes[1]), "a lost frame holds the previous shape"


def test_known_points_behind_the_camera_are_refused(sheet, camera) -> None:
    tracker = ShapeTracker(sheet, camera)
    truth = syn.cylinder_bend(sheet.rest, 3.0)
    with pytest.raises(InputError, match=r"known_points: particle 5 is at or behind the camera \(z = -0\.5"):
        tracker.initialize(
            camera.project(truth), np.arange(sheet.n), known_ids=[0, 5], known_points=[truth[0], [0, 0, -0.5]]
        )


def test_bad_sources_raise(tmp_path):
    with pytest.raises(ShapeServoError, match="does not exist"):
        open_source(str(tmp_path / "missing.mp4"))
    (tmp_path / "junk.mp4").write_bytes(b"not a video")
    with pytest.raises(ShapeServoError):
        open_source(str(tmp_path / "junk.mp4"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ShapeServoError, match="no images"):
        open_source(str(tmp_path / "empty"))


def test_template_from_photo(sheet, spec, renderer):
    R = cv2.Rodrigues(np.array([0.5, 0.2, 0.1]))[0]
    img = renderer.render(sheet.rest @ R.T + [0.01, 0.0, 0.55], noise_sigma=2.0, rng=np.random.default_rng(3))
    pt = template_from_photo(img, renderer.camera, marker_size_m=spec.marker_size, dictionary=spec.dictionary)
    assert pt.template.n == 80 and np.array_equal(pt.marker_ids, np.arange(80))
    est, true = pt.template.rest[:, :2], sheet.rest[:, :2]
    a, b = est - est.mean(0), true - true.mean(0)
    u, s, vt = np.linalg.svd(a.T @ b)
    rot = u @ vt
    err = np.linalg.norm(a @ rot - b, axis=1)
    scale = s.sum() / (a**2).sum()
    # corners from lines fitted to the marker edges: measured scale 0.9998 (cornerSubPix alone: 0.985)
    assert abs(scale - 1) < 0.005
    assert np.max(np.linalg.norm(scale * a @ rot - b, axis=1)) < 1.0e-3
    assert np.max(err) < 1.0e-3  # measured: max 0.53 mm (before the edge fit: 3.8 mm)


def test_template_from_photo_frontal_view(sheet, spec, renderer):
    img = renderer.render(sheet.rest + np.array([0.01, 0.0, 0.5]), noise_sigma=2.0, rng=np.random.default_rng(3))
    pt = template_from_photo(img, renderer.camera, marker_size_m=spec.marker_size, dictionary=spec.dictionary)
    est, true = pt.template.rest[:, :2], sheet.rest[pt.marker_ids, :2]
    a, b = est - est.mean(0), true - true.mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    assert np.max(np.linalg.norm(a @ (u @ vt) - b, axis=1)) < 1.0e-3  # measured: max 0.75 mm


def test_a_float_tiff_is_read_by_the_frame_rules_and_one_out_of_range_is_named(tmp_path) -> None:
    # OpenCV's 8-bit decoder refuses 32-bit samples: a float TIFF in [0, 1] was "not an image OpenCV can decode"
    ramp = np.linspace(0.0, 1.0, 48 * 64, dtype=np.float32).reshape(48, 64)
    cv2.imwrite(str(tmp_path / "ramp.tiff"), ramp)
    np.testing.assert_array_equal(read_gray(tmp_path / "ramp.tiff"), np.rint(ramp * 255).astype(np.uint8))
    cv2.imwrite(str(tmp_path / "counts.tif"), ramp * 4095)
    with pytest.raises(
        InputError, match=r"cannot read image .*counts\.tif: a float32 frame .* values in \[0\.0, 4095\.0\]"
    ):
        read_gray(tmp_path / "counts.tif")
    colour = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "colour.tiff"), colour)
    np.testing.assert_array_equal(read_gray(tmp_path / "colour.tiff"), cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY))


def test_a_damaged_tiff_is_one_error_without_opencv_s_log_lines(tmp_path, capfd: pytest.CaptureFixture[str]) -> None:
    # OpenCV printed "[ERROR:0@0.066] global grfmt_tiff.cpp:117 TIFF_Error TIFFFetchDirectory: ..." beside it
    image = np.random.default_rng(0).integers(0, 256, (100, 120), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "ok.tiff"), image)
    data = (tmp_path / "ok.tiff").read_bytes()
    (tmp_path / "bad.tiff").write_bytes(data[:200] + bytes(50) + data[250:400])
    level = cv2.utils.logging.getLogLevel()
    with pytest.raises(InputError, match=r"cannot read image .*bad\.tiff: not an image OpenCV can decode"):
        read_gray(tmp_path / "bad.tiff")
    assert capfd.readouterr().err == ""
    assert cv2.utils.logging.getLogLevel() == level
    with opencv_quiet(), opencv_quiet():  # nested: the outer one restores
        assert cv2.utils.logging.getLogLevel() == cv2.utils.logging.LOG_LEVEL_SILENT
    assert cv2.utils.logging.getLogLevel() == level
