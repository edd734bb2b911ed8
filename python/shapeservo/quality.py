"""Fit quality of a tracked shape and the ``lost`` verdict (see ``TrackResult.quality`` and ``TrackResult.lost``).

``converged`` only says that Algorithm 1 came to rest (RMS(v) <= eps). It also comes to rest on wrong
matches: ten random pixels pull the sheet hundreds of millimetres away, some particles behind the camera,
and still "converge". The Rust core measures every result (``pbd_core::quality``): the reprojection error
of the matches, the particles behind the camera, the relative edge-length error of the mesh and, for
known particles that are also matched, how far their matches are from their known points. The verdict
``lost`` is True when any of these holds (:class:`LossThresholds`, tuned on seeds 0-9 of
``benches/bench_tracking_loss.py`` and on the good frames of simulated servo runs, then frozen; the
known-particle bound came later, see below):

* a particle is at or behind the camera plane;
* the reprojection RMS of the matches exceeds ``reprojection_rms_px`` (40 px);
* the RMS relative edge-length error exceeds ``strain_rms`` (25 %): the shape was torn to fit the matches;
* nothing holds the shape: fewer than ``min_matches`` (3) matches and no known (gripped) particle, so the
  tracker only keeps its previous shape while the object may move away;
* a known (gripped) particle that is also matched has its match more than ``known_reprojection_px``
  (40 px) from its known point: the robot's forward kinematics and the image disagree about where the
  grip is, as after a slipped grasp, a wrong grasp offset or a wrong camera pose. The fit cannot absorb
  that (known particles are pinned), and the other matches hide it from the RMS: with the 9 x 10 sheet's
  four corners gripped and every particle matched, one corner's known point 5 cm off moves the RMS to
  5.9 px and this particle's error to 54 px.

Tuning: the good frames of the benchmark measured at most 2.5 px and 0.3 %, its first bad frames at least
140 px; the servo runs (``simulate`` a4-sheet seeds 0-1, shoe-sole 0, panda-sheet 0, and the simulated cell
of tests/test_cell_servo.py) measured up to 4.6 px in simulation, one cell frame of 19 px, and up to 5.5 %
strain while the grippers pull (a first choice of 10 px and 5 % stopped the cell and panda-sheet runs).
The known-particle bound came later and was not tuned: it is the RMS bound applied to one particle. Its
margin, measured on the servo runs' matched known particles (``simulate`` a4-sheet seeds 0 and 2,
panda-sheet 0, shoe-sole 0, a4-sheet-mujoco 0, card-gravity-mujoco 0; 3 px noise; with ``--perception
images`` the grippers hide their markers and no known particle is matched): at most 8.7 px. It finds a
disagreement of more than ~3.3 cm across the line of sight at 0.5 m with f = 600 px, not a smaller one.
Pixel noise alone crosses it where 40 px is a few σ: a4-sheet seeds 0-4 had no lost frame at σ = 3 and
10 px, 0-2 per run at 15 px and 3-6 at 20 px (every run converged, with up to 5 more iterations; the
fit moves the free particles onto their lines of sight, so their residuals do not tell the noise level
and the bound cannot follow it).

A servo loop should stop commanding the robots while ``lost`` and re-initialise the tracker from scratch
(:meth:`~shapeservo.ShapeTracker.initialize`) once good matches return.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shapeservo._validate import integer, real
from shapeservo.camera import Camera

__all__ = ["FitQuality", "LossThresholds", "is_lost", "loss_reason"]


@dataclass(frozen=True)
class FitQuality:
    """How well a tracked shape explains its matches and keeps its template's lengths.

    Attributes:
        matches: matches (visible particles) the fit was given.
        known: known (gripped) particles the fit was given.
        reprojection_rms_px, reprojection_max_px: RMS and largest angle between a match's line of sight and
            the direction of its particle, times the camera's focal length sqrt(fx fy): the pixel error near
            the principal point (0 without matches).
        behind_camera: particles at or behind the camera plane (z <= 0).
        strain_rms, strain_max: RMS and largest |relative length error| of the mesh edges
            (|x_i - x_j| - l_ij) / l_ij.
        known_matched: known particles that are also matched (0 when none is).
        known_reprojection_max_px: of those, the largest angle between the match's line of sight and the
            direction of the particle's known point, in the same pixels as ``reprojection_max_px``: how far
            the forward kinematics and the image disagree (0 when none is matched).
        known_worst: the particle of ``known_reprojection_max_px`` (-1 when none is matched).
    """

    matches: int
    known: int
    reprojection_rms_px: float
    reprojection_max_px: float
    behind_camera: int
    strain_rms: float
    strain_max: float
    known_matched: int
    known_reprojection_max_px: float
    known_worst: int

    @classmethod
    def from_core(
        cls, raw: tuple[int, float, float, int, float, float, int, float, int], camera: Camera, known: int
    ) -> FitQuality:
        """From the core's tuple (matches, rms rad, max rad, behind, strain rms, strain max, known matched,
        their max rad, the worst known particle or -1)."""
        matches, rms_rad, max_rad, behind, strain_rms, strain_max, known_matched, known_rad, worst = raw
        focal_px = math.sqrt(camera.K[0, 0] * camera.K[1, 1])
        return cls(
            matches, known, rms_rad * focal_px, max_rad * focal_px, behind, strain_rms, strain_max,
            known_matched, known_rad * focal_px, worst,
        )  # fmt: skip


@dataclass(frozen=True)
class LossThresholds:
    """When a tracked shape is declared lost (see the module docs); the defaults are the frozen tuned values."""

    reprojection_rms_px: float = 40.0
    strain_rms: float = 0.25
    min_matches: int = 3
    known_reprojection_px: float = 40.0

    def __post_init__(self) -> None:
        real("reprojection_rms_px", self.reprojection_rms_px, 0.0, lo_open=True)
        real("strain_rms", self.strain_rms, 0.0, lo_open=True)
        integer("min_matches", self.min_matches, 0)
        real("known_reprojection_px", self.known_reprojection_px, 0.0, lo_open=True)


def is_lost(quality: FitQuality, thresholds: LossThresholds) -> bool:
    """The ``lost`` verdict of a fit (any of the conditions of the module docs)."""
    return loss_reason(quality, thresholds) is not None


def loss_reason(quality: FitQuality, thresholds: LossThresholds) -> str | None:
    """Why a fit is lost, in words (every condition that holds, ``"; "``-joined), or None when it is not."""
    reasons = []
    if quality.behind_camera > 0:
        reasons.append(f"{quality.behind_camera} particles at or behind the camera")
    if quality.reprojection_rms_px > thresholds.reprojection_rms_px:
        reasons.append(f"reprojection RMS {quality.reprojection_rms_px:.3g} px > {thresholds.reprojection_rms_px:g} px")
    if quality.strain_rms > thresholds.strain_rms:
        reasons.append(f"edge-length error RMS {100 * quality.strain_rms:.3g} % > {100 * thresholds.strain_rms:g} %")
    if quality.known == 0 and quality.matches < thresholds.min_matches:
        reasons.append(f"{quality.matches} matches and no known particle (< {thresholds.min_matches})")
    if quality.known_reprojection_max_px > thresholds.known_reprojection_px:
        reasons.append(
            f"known particle {quality.known_worst}'s match is {quality.known_reprojection_max_px:.3g} px from its "
            f"known point (> {thresholds.known_reprojection_px:g} px: a slipped grasp or a wrong camera pose?)"
        )
    return "; ".join(reasons) or None
