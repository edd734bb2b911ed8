"""The core under hostile use: size and budget limits, Ctrl-C, two threads on one tracker, the GIL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest
from shapeservo import ShapeTracker, Template
from shapeservo import synthetic as syn
from shapeservo.errors import InputError, RunError, TrackerBusyError


def test_huge_grid_is_refused_before_allocating() -> None:
    with pytest.raises(InputError, match=r"particles \(rows x cols\) = 18446744073709551615 exceeds the limit"):
        Template.grid(2**32, 2**32, 0.3, 0.2)
    with pytest.raises(InputError, match="exceeds the limit of 1000000"):
        Template.grid(100_000, 100_000, 0.3, 0.2)


def test_grid_with_overflowing_edge_lengths_is_refused() -> None:
    with pytest.raises(InputError, match=r"width = 1e\+?300"):
        Template.grid(3, 3, 1e300, 1e300)


def test_far_rest_points_are_refused() -> None:
    with pytest.raises(InputError, match="rest point coordinate = 10000000 is out of range"):
        Template(np.array([[0.0, 0.0, 0.0], [1e7, 0.0, 0.0], [0.0, 1.0, 0.0]]))


def test_a_vertex_with_too_many_neighbours_is_refused() -> None:
    # A fan of 9,000 triangles around vertex 0: 40 million second-order neighbour pairs.
    k = 9000
    angle = np.linspace(0.0, 2 * np.pi, k + 1)[:-1]
    rim = np.column_stack([np.cos(angle), np.sin(angle), np.zeros(k)])
    points = np.vstack([[0.0, 0.0, 0.0], rim])
    triangles = np.array([[0, 1 + i, 1 + (i + 1) % k] for i in range(k)], dtype=np.int64)
    with pytest.raises(InputError, match="second-order neighbour pairs"):
        Template(points, triangles)


@pytest.mark.parametrize(
    ("name", "value"), [("max_iters", 10**18), ("max_iters", 10_000_001), ("solver_iters", 10_001)]
)
def test_absurd_budgets_are_refused(sheet, camera, name: str, value: int) -> None:
    with pytest.raises(InputError, match=f"{name} = .* is out of range"):
        ShapeTracker(sheet, camera, **{name: value})


def _interrupted_call(setup: str, call: str, start: str) -> str:
    """A child script: ``setup``, "ready", then ``call`` on ``tracker``; on Ctrl-C it prints whether the
    tracker's shape is still ``start`` and when the interrupt came."""
    body = f"""
import sys, time
import numpy as np
from shapeservo import RefineParams, ShapeTracker, Template
from shapeservo import synthetic as syn
{textwrap.dedent(setup).strip()}
print("ready", flush=True)
try:
    {call}
except KeyboardInterrupt:
    kept = bool(np.array_equal(tracker.shape, {start}))
    print(f"interrupted kept={{kept}} at={{time.monotonic()}}", flush=True)
    sys.exit(0)
print("finished", flush=True)
"""
    return body


_LONG_TRACK = _interrupted_call(  # 10 million iterations would take hours
    """
    t = Template.grid(60, 60, 0.6, 0.6)
    tracker = ShapeTracker(t, syn.default_camera(), max_iters=10_000_000, eps=0.0)
    start = syn.cylinder_bend(t.rest, 0.0)
    tracker.reset(start)
    """,
    "tracker.track(np.empty((0, 2)), np.empty(0, np.int64), known_ids=[0], known_points=[[0.0, 0.0, 0.4]])",
    "start",
)


_HEAVY_CONSTRUCTOR = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from shapeservo import ShapeTracker, Template
    from shapeservo import synthetic as syn
    how = sys.argv[1]
    points = np.random.default_rng(0).uniform(-1.0, 1.0, (200_000, 3)) * [1.0, 1.0, 0.0]
    sheet = Template.grid(500, 500, 1.0, 1.0) if how == "tracker" else None
    print("ready", flush=True)
    try:
        if how == "grid":
            Template.grid(1000, 1000, 1.0, 1.0)
        elif how == "delaunay":
            Template(points)
        else:
            ShapeTracker(sheet, syn.default_camera())  # the colourings of 250,000 particles
    except KeyboardInterrupt:
        print(f"interrupted at={time.monotonic()}", flush=True)
        sys.exit(0)
    print("finished", flush=True)
    """
)


_LONG_REFINE = _interrupted_call(  # about 0.3 s a step: minutes of Levenberg-Marquardt without the signal
    """
    t = Template.grid(100, 100, 0.6, 0.6)
    camera = syn.default_camera()
    truth = syn.cylinder_bend(t.rest, 3.0)
    pixels = camera.project(truth) + np.random.default_rng(0).normal(0.0, 1.0, (t.n, 2))
    tracker = ShapeTracker(t, camera, refine=RefineParams(max_iters=1000, tolerance=1e-15))
    tracker.reset(truth)
    """,
    "tracker.track(pixels, np.arange(t.n), refine=True)",
    "truth",
)


_REFINE_OUT_OF_MEMORY = textwrap.dedent(
    """
    import re, resource, sys
    import numpy as np
    import shapeservo as ss
    from shapeservo import synthetic as syn
    t = ss.Template.grid(100, 100, 0.6, 0.6)
    camera = syn.default_camera()
    truth = syn.cylinder_bend(t.rest, 3.0)
    tracker = ss.ShapeTracker(t, camera)
    tracker.reset(truth)
    pixels, ids = camera.project(truth), np.arange(t.n)
    # argv[1] MB (150 by default) more address space than is in use: the refinement needs 300-400 MB here
    used = int(re.search(r"VmSize:\\s+(\\d+) kB", open("/proc/self/status").read()).group(1)) * 1024
    headroom = int(sys.argv[1]) if len(sys.argv) > 1 else 150
    resource.setrlimit(resource.RLIMIT_AS, (used + headroom * 10**6, resource.RLIM_INFINITY))
    try:
        tracker.track(pixels, ids, refine=True)
        print("refined", flush=True)
    except ss.OutOfMemoryError as e:
        assert isinstance(e, MemoryError) and isinstance(e, ss.RunError)
        print(f"out of memory kept={np.array_equal(tracker.shape, truth)}: {e}", flush=True)
    if len(sys.argv) > 1:  # a plain track, still under the limit
        try:
            tracker.track(pixels, ids)
            print("under the limit: tracked", flush=True)
        except ss.OutOfMemoryError as e:
            print(f"under the limit: {e}", flush=True)
    resource.setrlimit(resource.RLIMIT_AS, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
    print(f"then tracked={tracker.track(pixels, ids).converged}", flush=True)
    """
)


def _sigint_after_ready(script: str, *args: str) -> tuple[str, float]:
    """Runs `script` in a child, sends SIGINT 0.5 s after it prints "ready"; returns (its next output, latency s)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-c", script, *args]
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
    assert child.stdout is not None
    assert child.stdout.readline().strip() == "ready"
    time.sleep(0.5)  # well inside the call
    sent = time.monotonic()
    child.send_signal(signal.SIGINT)
    out, _ = child.communicate(timeout=30)
    assert child.returncode == 0, out
    assert out.startswith("interrupted"), out
    return out, float(out.split("at=")[1]) - sent


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT semantics are POSIX")
def test_ctrl_c_stops_a_long_track_with_keyboard_interrupt() -> None:
    out, latency = _sigint_after_ready(_LONG_TRACK)  # 10 million iterations would take hours
    assert out.startswith("interrupted kept=True"), out
    assert latency < 2.0, f"KeyboardInterrupt came {latency:.2f} s after SIGINT"  # generous: ~20 ms expected


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT semantics are POSIX")
def test_ctrl_c_stops_a_long_refinement_and_keeps_the_shape() -> None:
    # The Levenberg-Marquardt loop asks the stop check before every step (~0.3 s at 10,000 particles);
    # it asked none, so Ctrl-C came after the whole fit, and Algorithm 1's shape had been stored
    out, latency = _sigint_after_ready(_LONG_REFINE)
    assert out.startswith("interrupted kept=True"), out
    assert latency < 2.0, f"KeyboardInterrupt came {latency:.2f} s after SIGINT"  # one step expected


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS and /proc/self/status")
def test_a_refinement_without_memory_for_its_factor_raises_and_keeps_the_shape() -> None:
    # An allocation that failed in the core aborted the process ("memory allocation of N bytes failed")
    run = subprocess.run([sys.executable, "-c", _REFINE_OUT_OF_MEMORY], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    first, second = run.stdout.splitlines()
    assert first.startswith("out of memory kept=True: refinement: the sparse Cholesky factor"), first
    assert "nothing was changed" in first
    assert second == "then tracked=True"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS and /proc/self/status")
def test_no_address_space_limit_aborts_the_interpreter() -> None:
    # The core's large buffers are allocated fallibly, its small ones are not: at 3 of 13 limits the small
    # allocation after a large one that just fitted aborted the process ("memory allocation of 2048 bytes
    # failed"); the extension's allocator now keeps a reserve for them (crates/py_shapeservo/src/reserve.rs).
    # Every limit from 0 to 300 MB above the address space in use, 10 MB apart, and 600 MB (room for the
    # refinement, which needs 300-400 MB here): a result or OutOfMemoryError, never an abort; then a plain
    # track under the same limit, refused where the reserve was spent and cannot be taken again.
    refined, refused = {}, {}
    for headroom in [*range(0, 310, 10), 600]:
        cmd = [sys.executable, "-c", _REFINE_OUT_OF_MEMORY, str(headroom)]
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, f"{headroom} MB: rc {run.returncode}: {run.stderr[-500:]}"
        first, under, last = run.stdout.splitlines()
        assert first.startswith("out of memory kept=True") or first == "refined", f"{headroom} MB: {first}"
        reserve = "under the limit: shapeservo._core's reserve against running out of memory during a call: out of"
        assert under == "under the limit: tracked" or under.startswith(reserve), f"{headroom} MB: {under}"
        assert last == "then tracked=True", f"{headroom} MB: {last}"
        refined[headroom], refused[headroom] = first == "refined", under != "under the limit: tracked"
    assert not refined[0] and refined[600], refined  # the sweep spans both outcomes
    assert refused[0] and not refused[600], refused


def test_a_refinement_refused_after_tracking_leaves_the_tracker_as_it_was(sheet, camera) -> None:
    # track(refine=True) ran Algorithm 1 and stored its shape before the refinement refused its input
    truth = syn.cylinder_bend(sheet.rest, 5.0)
    tracker = ShapeTracker(sheet, camera)
    tracker.initialize(camera.project(truth), np.arange(sheet.n))
    before = tracker.shape.copy()
    one_ray = np.tile([[100.0, 100.0]], (3, 1))
    with pytest.raises(InputError, match="lie on one line of sight"):
        tracker.track(one_ray, [5, 17, 63], refine=True)
    assert np.array_equal(tracker.shape, before)
    fresh = ShapeTracker(sheet, camera)
    fresh.reset(before)
    pixels, ids = camera.project(syn.cylinder_bend(sheet.rest, 4.0)), np.arange(sheet.n)
    assert np.array_equal(tracker.track(pixels, ids).shape, fresh.track(pixels, ids).shape)


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT semantics are POSIX")
@pytest.mark.parametrize("how", ["grid", "delaunay", "tracker"])
def test_ctrl_c_stops_a_long_construction(how: str) -> None:
    _, latency = _sigint_after_ready(_HEAVY_CONSTRUCTOR, how)  # seconds of work without the signal
    assert latency < 2.0, f"{how}: KeyboardInterrupt came {latency:.2f} s after SIGINT"  # ~20-300 ms expected


def test_two_threads_on_one_tracker_get_tracker_busy_error(camera) -> None:
    t = Template.grid(60, 60, 0.6, 0.6)
    tracker = ShapeTracker(t, camera, max_iters=3000, eps=0.0)
    tracker.reset(syn.cylinder_bend(t.rest, 0.0))
    args = (np.empty((0, 2)), np.empty(0, np.int64))
    known = {"known_ids": [0], "known_points": [[0.0, 0.0, 0.45]]}
    done: list[int] = []
    first = threading.Thread(target=lambda: done.append(tracker.track(*args, **known).iterations))
    first.start()
    time.sleep(0.1)
    assert first.is_alive(), "the first call should still be running (3000 iterations on 3,600 particles)"
    with pytest.raises(TrackerBusyError, match="in use by another thread") as caught:
        tracker.track(*args, **known)
    assert isinstance(caught.value, RunError) and isinstance(caught.value, RuntimeError)
    first.join()
    assert done == [3000], "the first call is not disturbed"
    assert tracker.track(*args, **known).iterations == 3000, "usable again afterwards"


def test_two_threads_on_one_controller_get_tracker_busy_error() -> None:
    # the second thread's step raised pyo3's bare "RuntimeError: Already borrowed"
    from shapeservo import Patch, ShapeController

    t = Template.grid(100, 100, 0.6, 0.6)
    grasp = np.eye(4)
    grasp[2, 3] = 0.5
    patches = [Patch.from_shape(np.array(ids), t.rest, grasp) for ids in ([0, 1, 100], [9999, 9998, 9899])]
    controller = ShapeController(t, patches, solver_iters=10000)  # a step of about 0.8 s
    lift = np.array([0.0, 0.0, 0.5])
    args = (t.rest + lift, syn.cylinder_bend(t.rest, 3.0) + lift, np.stack([grasp, grasp]))
    done: list[object] = []
    first = threading.Thread(target=lambda: done.append(controller.step(*args)))
    first.start()
    time.sleep(0.1)
    assert first.is_alive(), "the first step should still be running"
    with pytest.raises(TrackerBusyError, match="this controller is in use by another thread"):
        controller.step(*args)
    first.join()
    assert len(done) == 1, "the first step is not disturbed"


def _max_gap_while(work) -> tuple[float, float]:
    """Runs `work` in a thread; returns (its duration, the longest stall of this thread meanwhile)."""
    worker = threading.Thread(target=work)
    begin = time.perf_counter()
    worker.start()
    last, gap = begin, 0.0
    while worker.is_alive():
        now = time.perf_counter()
        gap, last = max(gap, now - last), now
    worker.join()
    return time.perf_counter() - begin, gap


def test_heavy_constructors_release_the_gil(camera) -> None:
    made: list[Template] = []
    duration, gap = _max_gap_while(lambda: made.append(Template.grid(300, 300, 0.6, 0.6)))
    assert len(made) == 1 and made[0].n == 90_000
    assert gap < 0.5 * duration, f"Template.grid(300, 300): {duration * 1e3:.0f} ms, stall {gap * 1e3:.0f} ms"
    duration, gap = _max_gap_while(lambda: ShapeTracker(made[0], camera))
    assert gap < 0.5 * duration, f"ShapeTracker(90,000): {duration * 1e3:.0f} ms, stall {gap * 1e3:.0f} ms"
