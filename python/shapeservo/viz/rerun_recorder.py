"""A :class:`~shapeservo.viz.records.Recorder` that writes a Rerun recording (.rrd) or streams to a viewer.

Rows are buffered and sent as columns (``send_columns``) every ``flush_s`` seconds (1 s to a
file, 0.2 s to a live viewer) or every 500 frames: one call per entity per batch instead of one
``log`` per entity per frame. A call costs a fixed ~0.1-0.5 ms of Python whatever its length, so
batching is what keeps recording under a millisecond per iteration for the 64-particle sheet
(benches/bench_recording.py). Camera images are logged as they come (JPEG, not buffered).
Entity paths and colours: docs/viewing.md.
"""

from __future__ import annotations

import os
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from shapeservo._io import check_output
from shapeservo.errors import InputError, OutputError, RunError
from shapeservo.viz.records import Frame, Scene

__all__ = ["RerunRecorder", "import_rerun"]

VIZ_EXTRA = 'the Rerun SDK is not installed: pip install "shapeservo[viz]"'
_MESHES = ("true", "tracked", "predicted")
_MAX_PENDING = 500


def import_rerun() -> Any:
    """The ``rerun`` module, or an :class:`InputError` naming the extra to install."""
    try:
        import rerun
    except ImportError as exc:
        raise InputError(f"recording and viewing need {VIZ_EXTRA}") from exc
    return rerun


#: How long :func:`_check_viewer` waits for the viewer's port to accept a connection.
VIEWER_PROBE_S = 2.0


def _check_viewer(url: str) -> None:
    """Refuses, before the run, a viewer URL nothing listens at: Rerun's stream retries an unreachable
    viewer in the background and fails only when the recording is closed, after the run."""
    import socket
    from urllib.parse import urlsplit

    try:
        parts = urlsplit(str(url))
        host, port = parts.hostname, parts.port
    except ValueError as exc:
        raise InputError(f"--connect {url}: not a URL ({exc})") from None
    if not parts.scheme.startswith("rerun") or host is None:
        raise InputError(f"--connect {url}: expected a Rerun URL such as rerun+http://127.0.0.1:9876/proxy")
    port = 9876 if port is None else port  # the viewer's default gRPC port
    try:
        socket.create_connection((host, port), timeout=VIEWER_PROBE_S).close()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise RunError(
            f"--connect {url}: no Rerun viewer answers at {host}:{port} ({reason}); start one "
            "(shapeservo view --help) or record with --record FILE.rrd"
        ) from None


class RerunRecorder:
    """Records to ``path`` (.rrd), or streams to a spawned viewer (``spawn``) or one at ``connect`` (a URL).

    ``path`` is checked here, before the run starts (an existing file needs ``overwrite``); the
    recording goes to a hidden sibling and is renamed into place by :meth:`close`.
    """

    def __init__(
        self,
        path: str | Path | None = None,
        *,
        spawn: bool = False,
        connect: str | None = None,
        flush_s: float | None = None,
        overwrite: bool = False,
    ) -> None:
        if (path is not None) + spawn + (connect is not None) != 1:
            raise InputError("give exactly one of path, spawn=True or connect=URL")
        flush_s = (1.0 if path is not None else 0.2) if flush_s is None else float(flush_s)
        if not flush_s >= 0:
            raise InputError(f"flush_s = {flush_s} is out of range: >= 0")
        self._rr = import_rerun()
        if spawn:  # before the run: a machine without a display cannot show the viewer
            from shapeservo.viz.server import check_display

            try:
                check_display()
            except RunError as exc:
                raise RunError(
                    f"{exc}; record with --record FILE.rrd and open it with shapeservo view FILE.rrd --web"
                ) from exc
        if connect is not None:
            _check_viewer(connect)
        if path is not None and Path(path).suffix.lower() != ".rrd":
            raise InputError(f"recording {path}: the name must end in .rrd (Rerun's file format)")
        self._path = None if path is None else check_output(path, overwrite=overwrite, kind="file")
        self._spawn, self._connect, self._flush_s = spawn, connect, flush_s
        self._tmp: Path | None = None
        self._rec: Any = None
        self._scene: Scene | None = None
        self._rows: dict[tuple[str, str], list[tuple[int, Any]]] = defaultdict(list)
        self._joints: dict[str, Any] = {}
        self._viewer: Any = None
        self._pending = 0
        self._last_flush = 0.0

    # ------------------------------------------------------------------ the Recorder protocol

    def start(self, scene: Scene) -> None:
        rr = self._rr
        from shapeservo.viz.layout import blueprint, log_static

        self._scene = scene
        self._rec = rr.RecordingStream("shapeservo", recording_id=None)
        bp = blueprint(scene)
        try:
            if self._path is not None:
                parent = self._path.absolute().parent
                parent.mkdir(parents=True, exist_ok=True)
                self._tmp = parent / f".{self._path.name}.tmp-{os.getpid()}"
                self._rec.save(self._tmp, default_blueprint=bp)
            elif self._spawn:
                from shapeservo.viz.server import spawn_viewer

                self._viewer = spawn_viewer()
                self._rec.connect_grpc(self._viewer.url, default_blueprint=bp)
            else:
                self._rec.connect_grpc(self._connect, default_blueprint=bp)
        except (RuntimeError, OSError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise RunError(
                f"cannot start the Rerun viewer ({first}); record with --record FILE.rrd and open it with "
                "shapeservo view FILE.rrd --web"
            ) from exc
        self._joints = log_static(rr, self._rec, scene)
        self._last_flush = time.monotonic()

    def record(self, frame: Frame) -> None:
        k = frame.index
        rows = self._rows
        for name in _MESHES:
            x = getattr(frame, name)
            if x is not None:
                rows[("mesh", f"world/camera/{name}")].append((k, np.array(x, dtype=np.float32)))
        if frame.tracked is not None:
            rows[("reproject", "world/camera/image/tracked")].append((k, np.array(frame.tracked)))
        if frame.pixels is not None:
            rows[("points2d", "world/camera/image/detected")].append((k, np.array(frame.pixels, dtype=np.float32)))
        if frame.camera_from_ee is not None:
            for arm, pose in zip(self._scene_arms(), frame.camera_from_ee, strict=True):
                rows[("pose", f"world/camera/grippers/{arm}")].append((k, np.array(pose)))
        for arm, q in zip(self._scene_arms(), frame.qs, strict=True):
            rows[("joints", arm)].append((k, np.array(q)))
        for key, value in frame.scalars.items():
            rows[("scalar", key)].append((k, float(value)))
        if frame.image is not None:
            self._log_image(k, frame.image)
        self._pending += 1
        if self._pending >= _MAX_PENDING or time.monotonic() - self._last_flush >= self._flush_s:
            self.flush()

    def close(self) -> None:
        if self._rec is None:
            return
        self.flush()
        try:
            self._rec.flush()
        except RuntimeError as exc:  # a stream whose viewer went away (a file sink raises nothing)
            self._rec = None
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise RunError(f"cannot send the recording to the Rerun viewer at {self._target()}: {first}") from exc
        self._rec.disconnect()
        self._rec = None
        if self._tmp is not None and self._path is not None:
            self._check_written(self._tmp, self._path)
            os.replace(self._tmp, self._path)

    def discard(self) -> None:
        """Ends the recording without writing its file (the run failed or was interrupted); a stream to
        a viewer is only disconnected (the viewer keeps what it was sent)."""
        rec, self._rec = self._rec, None
        if rec is not None:
            rec.disconnect()
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)

    def _target(self) -> str:
        return str(self._connect) if self._connect is not None else "the spawned viewer"

    @staticmethod
    def _check_written(tmp: Path, path: Path) -> None:
        """Refuses a recording that does not read back whole: Rerun's file sink logs a failed write (a
        full disk) but raises nothing, and leaves a file without its footer."""
        from shapeservo.viz.server import recording_fault

        fault = recording_fault(tmp)
        if fault is not None:
            tmp.unlink(missing_ok=True)
            raise OutputError(
                f"cannot write recording {path}: the file written {fault} (is the disk full?); "
                "nothing was written there"
            )

    # ------------------------------------------------------------------ columns

    def flush(self) -> None:
        """Sends the buffered rows as one column batch per entity."""
        rr, scene = self._rr, self._scene
        assert scene is not None and self._rec is not None, "start() first"
        for (kind, entity), rows in self._rows.items():
            if not rows:
                continue
            ks = np.fromiter((k for k, _ in rows), dtype=np.int64, count=len(rows))
            indexes = [
                rr.TimeColumn(scene.timeline, sequence=ks),
                rr.TimeColumn(scene.time_name, duration=ks * scene.period_s),
            ]
            for path, columns in self._columns(kind, entity, [v for _, v in rows]):
                self._rec.send_columns(path, indexes=indexes, columns=columns)
            rows.clear()
        self._pending = 0
        self._last_flush = time.monotonic()

    def _columns(self, kind: str, entity: str, values: list[Any]) -> list[tuple[str, Any]]:
        rr, scene = self._rr, self._scene
        assert scene is not None
        n = len(values)
        if kind == "mesh":
            v = np.stack(values)
            cols = rr.Mesh3D.columns(vertex_positions=v.reshape(-1, 3)).partition(np.full(n, v.shape[1]))
            return [(entity, cols)]
        if kind == "reproject":
            x = np.stack(values)
            px = x @ scene.camera_K.T
            px = (px[..., :2] / px[..., 2:3]).astype(np.float32)
            return [(entity, rr.Points2D.columns(positions=px.reshape(-1, 2)).partition(np.full(n, x.shape[1])))]
        if kind == "points2d":
            lengths = np.array([len(p) for p in values])
            pos = np.concatenate(values) if lengths.sum() else np.empty((0, 2), np.float32)
            return [(entity, rr.Points2D.columns(positions=pos).partition(lengths))]
        if kind == "pose":
            t = np.stack(values)
            # rows of 9 (row-major, as Rerun reads a flat 3x3): 3x faster to convert than (n, 3, 3)
            return [(entity, rr.Transform3D.columns(translation=t[:, :3, 3], mat3x3=t[:, :3, :3].reshape(-1, 9)))]
        if kind == "joints":
            q = np.stack(values)
            arm = entity
            return [
                (f"world/arms/{arm}/joints/{joint.name}", joint.columns(rr, q[:, j]))
                for j, joint in enumerate(self._joints[arm])
            ]
        return [(entity, rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))]

    def _log_image(self, k: int, image: np.ndarray) -> None:
        import cv2

        scene = self._scene
        assert scene is not None
        ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])
        if not ok:
            raise RunError(f"frame {k}: cannot encode the camera image ({image.shape}, {image.dtype})")
        self._rec.set_time(scene.timeline, sequence=k)
        self._rec.set_time(scene.time_name, duration=k * scene.period_s)
        self._rec.log("world/camera/image", self._rr.EncodedImage(contents=jpeg.tobytes(), media_type="image/jpeg"))

    def _scene_arms(self) -> list[str]:
        assert self._scene is not None
        return [a.name for a in self._scene.arms]
