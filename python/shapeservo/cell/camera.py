"""Camera sources behind one protocol: an OpenCV capture (index, video file, stream URL), an image folder,
or the simulated renderer drawing the simulated world's current shape.

:meth:`FrameSource.read` returns a frame newer than the last one it returned, or raises
:class:`~shapeservo.errors.CameraError` when none arrives within its timeout (a camera that stopped
delivering, or a late frame): the loop then stops commanding the robots.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from shapeservo._validate import UInt8Array
from shapeservo.errors import CameraError, InputError
from shapeservo.sim.perception import Observation, average_frames
from shapeservo.sim.rendered import RenderedView

__all__ = ["CameraPerception", "CaptureSource", "Frame", "FrameSource", "RenderedSource", "open_camera"]


@dataclass(frozen=True)
class Frame:
    """One image (2D uint8), when it was taken (``time.monotonic()``, s) and its name."""

    image: UInt8Array
    t: float
    name: str


class FrameSource(Protocol):
    def read(self, timeout_s: float) -> Frame:
        """The next frame; CameraError when none arrives within ``timeout_s``."""
        ...

    def close(self) -> None: ...


class CaptureSource:
    """Frames of :func:`shapeservo.perception.open_source` (camera index, video file, stream URL, image folder).

    A reader thread pulls frames as the device delivers them. From a live camera (an index or a
    URL) only the newest is kept, so a slow loop never works on a stale frame; a file or a folder
    (``finite``) gives every frame in order. Its end is a camera that stopped.
    """

    def __init__(self, source: str | int) -> None:
        from shapeservo.perception import as_gray, open_source

        self.finite = not (isinstance(source, int) or source.isdigit() or "://" in source)
        self._frames = open_source(source)
        self._gray = as_gray
        self._slot: queue.Queue[Frame | Exception | None] = queue.Queue(maxsize=1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._pull, name="camera-reader", daemon=True)
        self._thread.start()
        self.source = source
        self._ended = False

    def _put(self, item: Frame | Exception | None) -> None:
        while not self._stop.is_set():
            if not self.finite:
                with contextlib.suppress(queue.Empty):
                    self._slot.get_nowait()  # a live camera: drop the unread older frame
            try:
                self._slot.put(item, timeout=0.05)
                return
            except queue.Full:
                continue

    def _pull(self) -> None:
        try:
            for name, img in self._frames:
                if self._stop.is_set():
                    return
                if img is not None:
                    self._put(Frame(self._gray(img), time.monotonic(), name))
        except Exception as exc:  # handed to the loop's thread, which raises it as a CameraError
            self._put(exc)
            return
        self._put(None)

    def read(self, timeout_s: float) -> Frame:
        if self._ended:
            raise CameraError(f"camera {self.source!r} stopped delivering frames")
        try:
            item = self._slot.get(timeout=timeout_s)
        except queue.Empty:
            raise CameraError(f"camera {self.source!r}: no frame within {timeout_s * 1e3:.0f} ms") from None
        if item is None:
            self._ended = True
            raise CameraError(f"camera {self.source!r} stopped delivering frames (end of the source)")
        if isinstance(item, Exception):
            self._ended = True
            raise CameraError(f"camera {self.source!r} failed: {item}") from item
        return item

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)


class _ShapeSource(Protocol):
    def shape(self) -> np.ndarray: ...


class RenderedSource:
    """The simulated camera: each read renders the simulated world's current shape (:class:`RenderedView`).

    Rendering happens in the caller's thread; a frame that took longer than the timeout is late
    and refused.
    """

    def __init__(self, view: RenderedView, world: _ShapeSource, rng: np.random.Generator) -> None:
        self.view, self.world, self.rng = view, world, rng
        self.frames = 0
        self.stalled = False  # fault injection: the camera stops delivering

    def read(self, timeout_s: float) -> Frame:
        if self.stalled:
            time.sleep(timeout_s)
            raise CameraError(f"simulated camera: no frame within {timeout_s * 1e3:.0f} ms")
        t0 = time.monotonic()
        image = self.view.image(self.world.shape(), self.rng)
        took = time.monotonic() - t0
        if took > timeout_s:
            raise CameraError(f"simulated camera: frame late ({took * 1e3:.0f} ms > {timeout_s * 1e3:.0f} ms)")
        self.frames += 1
        return Frame(image, t0, f"render#{self.frames}")

    def close(self) -> None:
        pass


def open_camera(source: Any) -> CaptureSource:
    """A capture source from a camera index, a video file, a stream URL or an image folder (InputError if not)."""
    if isinstance(source, bool) or not isinstance(source, int | str):
        raise InputError(f"camera source must be an index, a path or a URL, got {source!r}")
    return CaptureSource(source)


class CameraPerception:
    """Matches in a camera's frames: ArUco detections (a marker centred on each particle), optionally
    ``matches = (lo, hi)`` of them drawn per frame and ``jitter_px`` of Gaussian noise added (simulated
    cells only: both mirror ``simulate --perception images``)."""

    def __init__(
        self,
        source: FrameSource,
        matcher: Any,
        rng: np.random.Generator,
        *,
        matches: tuple[int, int] | None = None,
        jitter_px: float = 0.0,
    ) -> None:
        self.source, self.matcher, self.rng = source, matcher, rng
        self.matches, self.jitter_px = matches, float(jitter_px)

    def detect(self, timeout_s: float) -> tuple[Observation, Frame]:
        """Every marker detected in the next frame."""
        frame = self.source.read(timeout_s)
        res = self.matcher.match(frame.image)
        px = np.asarray(res.pixels, dtype=np.float64)
        if self.jitter_px > 0 and len(px):
            px = px + self.rng.normal(0.0, self.jitter_px, px.shape)
        return Observation(np.ascontiguousarray(px), np.asarray(res.ids, dtype=np.int64), len(res.ids)), frame

    def frame(self, timeout_s: float) -> tuple[Observation, int]:
        """One loop frame: the matches (drawn among the detections when ``matches`` is set) and the detected count."""
        det, _ = self.detect(timeout_s)
        n = len(det.ids)
        if self.matches is None:
            return det, n
        k = min(int(self.rng.integers(self.matches[0], self.matches[1] + 1)), n)
        pick = np.sort(self.rng.choice(n, size=k, replace=False)) if k else np.zeros(0, dtype=np.int64)
        return Observation(np.ascontiguousarray(det.pixels[pick]), det.ids[pick], n), n

    def static(self, frames: int, timeout_s: float, *, between: Callable[[], object] | None = None) -> Observation:
        """The particles seen in every one of ``frames`` frames of a still scene, pixels averaged.

        ``between`` is called after each frame (the loop keeps its robot links alive with it).
        """
        seen = []
        for _ in range(max(1, frames)):
            try:
                seen.append(self.detect(timeout_s)[0])
            except CameraError:
                if seen and getattr(self.source, "finite", False):
                    break  # a still image, or a folder with fewer frames: what it holds is the scene
                raise
            if between is not None:
                between()
        return average_frames(seen)
