"""What a run's seed draws besides the noise: the conditions of ``[vary]``.

Without ``[vary]`` the seed draws only the pixel noise and which particles are matched; the
controller drives each gripper to the pose that the desired shape fixes, so every seed of a
scenario follows one path and a sweep over seeds repeats one experiment. With ``[vary]`` each
seed is its own experiment:

* every arm's desired patch pose ``world_from_patch`` is moved by δ, each component uniform in
  [-a, a] (``desired_position_m`` = a, world axes), and turned about its own centre by a rotation
  of a uniformly random axis and an angle uniform in [0, θ] (``desired_rotation_deg`` = θ),
  applied in the world frame: ``world_from_patch' = [R_δ R | p + δ]``;
* the world's β (``template.true_bending``) is drawn log-uniformly in ``true_bending`` = [lo, hi]
  (the model's β, ``template.model_bending``, is left as it is: the study is of a model β
  against a true β it does not know);
* with ``initial_position_m`` / ``initial_rotation_deg``, every arm's initial patch pose (where the
  robot holds the sheet when the run starts) likewise.

Fixed patches are not moved. The initial and desired shapes are then the world's equilibria with
the grippers at the drawn poses, as for a scenario written with them. A draw is drawn again, up to
:data:`MAX_DRAWS` times, when the cell cannot realise it: when two held patches would pull
particles of the sheet further apart than they are at rest, in a configuration the draw moved
(:func:`overstretch_m`: an inextensible sheet cannot be stretched, though the PBD world would settle
somewhere; a configuration the draw leaves alone is the scenario's as written, checked as without
``[vary]``), or when an arm cannot reach a drawn pose (:class:`~shapeservo.errors.UnreachableError`
from the set-up's inverse kinematics). The draws come from their own stream
(``default_rng([seed, VARY_STREAM])``), apart from the noise's (``default_rng(seed)``): a run's
noise is the same with and without ``[vary]``, and a run depends only on its scenario and seed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pinocchio as pin

from shapeservo._validate import FloatArray
from shapeservo.errors import InputError, UnreachableError
from shapeservo.goal import template_of
from shapeservo.scenario import Scenario
from shapeservo.sim.setup import ServoSetup, build_setup, patch_targets

__all__ = ["MAX_DRAWS", "VARY_STREAM", "Draw", "Moves", "draw", "overstretch_m", "varied_setup"]

#: The second word of the draws' seed sequence (``[seed, VARY_STREAM]``); the noise uses ``seed`` alone.
VARY_STREAM = 0x76617279  # "vary"
#: Draws of one seed tried before its conditions are refused as out of reach or stretching the sheet.
MAX_DRAWS = 20
#: How much a draw may stretch the sheet (:func:`overstretch_m`, m) before it is drawn again: rounding only.
STRETCH_TOL_M = 1e-9


@dataclass(frozen=True)
class Moves:
    """What one configuration's draw did to each arm's patch (world frame): offset (m), turn (deg), axis."""

    offset_m: dict[str, list[float]]
    turn_deg: dict[str, float]
    turn_axis: dict[str, list[float]]


@dataclass(frozen=True)
class Draw:
    """One seed's conditions: the scenario they give and what was drawn (world frame, metres, degrees)."""

    scenario: Scenario
    attempt: int  # 1: the first draw was realisable
    true_bending: float
    desired: Moves
    initial: Moves | None = None  # None: the initial configuration is not varied

    def summary(self) -> dict[str, Any]:
        """The JSON-able record (``result.json``'s ``varied``)."""
        out: dict[str, Any] = {"attempt": self.attempt, "true_bending": self.true_bending}
        for which, moves in (("desired", self.desired), ("initial", self.initial)):
            if moves is not None:
                out[f"{which}_offset_m"] = moves.offset_m
                out[f"{which}_turn_deg"] = moves.turn_deg
                out[f"{which}_turn_axis"] = moves.turn_axis
        return out


def _move(
    s: Scenario, patches: dict[str, FloatArray], rng: np.random.Generator, position_m: float, rotation_deg: float
) -> tuple[dict[str, FloatArray], Moves]:
    """Every arm's pose in ``patches`` moved by U(-a, a)³ and turned by U(0, θ) about a random axis."""
    out = dict(patches)
    offsets: dict[str, list[float]] = {}
    turns: dict[str, float] = {}
    axes: dict[str, list[float]] = {}
    for arm in s.arms:  # in the scenario's order: the draws of a seed do not depend on anything else
        delta = rng.uniform(-position_m, position_m, 3)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = float(rng.uniform(0.0, np.radians(rotation_deg)))
        t = out[arm.name].copy()
        t[:3, :3] = pin.exp3(angle * axis) @ t[:3, :3]
        t[:3, 3] += delta
        out[arm.name] = t
        offsets[arm.name], turns[arm.name], axes[arm.name] = delta.tolist(), float(np.degrees(angle)), axis.tolist()
    return out, Moves(offsets, turns, axes)


def draw(s: Scenario, rng: np.random.Generator, *, attempt: int = 1) -> Draw:
    """One draw of ``s.vary`` from ``rng``: the scenario with the drawn poses and β (module docs).

    The order of the draws: the desired poses, β, then (only if ``[vary]`` moves it) the initial poses.
    """
    v = s.vary
    desired, desired_moves = _move(s, s.desired.patches, rng, v.desired_position_m, v.desired_rotation_deg)
    beta = s.template.true_bending
    if v.true_bending is not None:
        lo, hi = v.true_bending
        beta = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    initial, initial_moves = s.initial.patches, None
    if "initial" in v.moved:
        initial, initial_moves = _move(s, s.initial.patches, rng, v.initial_position_m, v.initial_rotation_deg)
    drawn = replace(
        s,
        desired=replace(s.desired, patches=desired),
        initial=replace(s.initial, patches=initial),
        template=replace(s.template, true_bending=beta),
    )
    return Draw(drawn, attempt, beta, desired_moves, initial_moves)


def overstretch_m(s: Scenario, rest: FloatArray, configs: tuple[str, ...] = ("initial", "desired")) -> float:
    """How much further apart (m) the patch poses of the configurations ``configs`` (``"initial"``,
    ``"desired"``) hold two particles of different patches than the rest shape ``rest`` has them, at
    most (<= 0: none is stretched; -inf: no configuration given).

    The rest distance bounds the distance of two points of an inextensible sheet in every shape where the
    rest shape is flat and convex (there it is their geodesic distance); elsewhere it is conservative.
    """
    worst = -np.inf
    for cfg in (getattr(s, which) for which in configs):
        groups, points = patch_targets(s, cfg, rest)  # camera frame: the same distances as in the world
        placed = list(zip(groups, np.split(points, np.cumsum([len(g) for g in groups])[:-1]), strict=True))
        for i, (ia, xa) in enumerate(placed):
            for ib, xb in placed[i + 1 :]:
                now = np.linalg.norm(xa[:, None, :] - xb[None, :, :], axis=2)
                at_rest = np.linalg.norm(rest[ia][:, None, :] - rest[ib][None, :, :], axis=2)
                worst = max(worst, float((now - at_rest).max()))
    return worst


def varied_setup(s: Scenario, seed: int) -> tuple[ServoSetup, Draw]:
    """The set-up of seed ``seed``'s draw and the draw.

    Raises:
        InputError: :data:`MAX_DRAWS` draws in a row stretched the sheet or were out of an arm's reach.
    """
    moved = s.vary.moved
    rng = np.random.default_rng([seed, VARY_STREAM])
    if not moved:  # only beta is drawn: the poses are the scenario's, checked as such
        d = draw(s, rng)
        return build_setup(d.scenario), d
    rest = template_of(s.template, s.template.true_bending).rest
    last = ""
    for attempt in range(1, MAX_DRAWS + 1):
        d = draw(s, rng, attempt=attempt)
        # only what the draw moves is checked: a configuration it leaves alone is the scenario's as written
        # (shoe-sole's initial one holds its sheet 0.1 mm beyond rest, which the world settles as without [vary])
        stretch = overstretch_m(d.scenario, rest, moved)
        if stretch > STRETCH_TOL_M:
            last = f"the drawn patch poses would stretch the sheet by {stretch * 1000:.1f} mm"
            continue
        try:
            return build_setup(d.scenario), d
        except UnreachableError as exc:
            last = str(exc)
    active = ", ".join(f"vary.{k} = {x:g}" for k, x in s.vary.pose_bounds.items() if x > 0)
    raise InputError(
        f"vary: {MAX_DRAWS} draws of seed {seed} were all out of reach or stretched the sheet (the last: {last}); "
        f"lower {active}"
    )
