"""`shapeservo eval-tracking`: tracking error and time against the number of matches on rendered frames."""

from __future__ import annotations

import json

from shapeservo.cli import main

ROW_KEYS = {"matches", "used_mean", "rmse_mm_mean", "rmse_mm_std", "rmse_mm_max", "ms_mean", "ms_median"}


def test_eval_tracking_writes_table_json_and_plot(tmp_path, capsys):
    out = tmp_path / "ev"
    rc = main(["eval-tracking", "--frames", "20", "--counts", "1,5,80", "--draws", "2", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "RMS mm" in text and "markers detected per frame" in text
    d = json.loads((out / "eval_tracking.json").read_text())
    assert d["frames"] == 20 and d["draws"] == 2
    assert {"detected_mean", "detected_min", "detection_error_px_median", "render_ms_median"} <= set(d)
    rows = d["rows"]
    assert [r["matches"] for r in rows] == [1, 5, 80] and all(set(r) == ROW_KEYS for r in rows)
    assert d["detected_min"] >= 40  # measured: about 60 of 80 markers (the gripped patches are hidden)
    assert rows[-1]["used_mean"] == d["detected_mean"]  # "80": every detected marker
    assert d["detection_error_px_median"] < 0.3  # measured: about 0.11 px
    # more matches, smaller error: measured 2.12 mm (1 match), 2.03 mm (5), 0.95 mm (all) on 20 frames
    assert rows[0]["rmse_mm_mean"] > rows[1]["rmse_mm_mean"] > rows[2]["rmse_mm_mean"]
    assert rows[2]["rmse_mm_mean"] < 0.6 * rows[0]["rmse_mm_mean"]
    assert all(r["ms_median"] < 50.0 for r in rows)
    png = (out / "eval_tracking.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
