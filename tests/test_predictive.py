"""The predictive controller: goal poses from the desired shape, excursions planned by the forward model."""

from __future__ import annotations

import numpy as np
import pytest
from shapeservo.errors import InputError
from shapeservo.predictive import PredictiveController, PredictiveParams
from shapeservo.scenario import load_scenario
from shapeservo.servo import build_setup


@pytest.fixture(scope="module")
def a4():
    return build_setup(load_scenario("a4-sheet"))


def _controller(st) -> PredictiveController:  # type: ignore[no-untyped-def]
    return PredictiveController(st.model_template, st.patches, params=PredictiveParams(eps_c=0.02))


def test_goal_poses_put_the_grasp_onto_the_desired_shape(a4) -> None:
    c = _controller(a4)
    goal = c.goal_poses(a4.desired_shape)
    np.testing.assert_allclose(goal, a4.camera_from_ee(a4.q_desired), atol=1e-9)


def test_at_the_goal_on_the_desired_branch_it_holds(a4) -> None:
    c = _controller(a4)
    poses = a4.camera_from_ee(a4.q_desired)
    out = c.step(a4.desired_shape, a4.desired_shape, poses)
    assert out.snapped and c.searches == 0
    np.testing.assert_allclose(out.camera_from_next, poses, atol=1e-12)


def test_on_the_mirrored_branch_it_plans_an_excursion_deterministically(a4) -> None:
    poses = a4.camera_from_ee(a4.q_initial)  # = the goal poses: only the branch differs
    outs = [_controller(a4).step(a4.initial_shape, a4.desired_shape, poses) for _ in range(2)]
    a, b = outs
    np.testing.assert_array_equal(a.camera_from_next, b.camera_from_next)  # no randomness
    assert not a.snapped
    # the via pose tilts the grippers (not a pose correction): well beyond one saturated step
    rel = [np.linalg.inv(p) @ t for p, t in zip(poses, a.camera_from_target, strict=True)]
    tilt = [np.degrees(np.arccos((np.trace(r[:3, :3]) - 1) / 2)) for r in rel]
    assert min(tilt) > 10.0

    # the predicted outcome of the plan is the desired branch (RMS well inside eps_c), the start is not
    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum((x - a4.desired_shape) ** 2, axis=1))))

    assert rms(a4.initial_shape) > 0.05 and rms(a.predicted) < 0.02
    moves = zip(poses, a.camera_from_next, strict=True)
    step = [np.linalg.norm(n[:3, 3] - p[:3, 3]) for p, n in moves]
    assert max(step) <= 0.01 + 1e-12  # saturated


def test_bad_input_is_refused(a4) -> None:
    c = _controller(a4)
    with pytest.raises(InputError, match="camera_from_ee has 1 poses for 2 patches"):
        c.step(a4.initial_shape, a4.desired_shape, a4.camera_from_ee(a4.q_initial)[:1])
    with pytest.raises(InputError, match="shape control needs at least one patch"):
        PredictiveController(a4.model_template, [])
    # predict and goal_poses of wrong arguments: the core's own TypeError, or an IndexError
    poses = a4.camera_from_ee(a4.q_initial)
    with pytest.raises(InputError, match=r"shape must be a real numeric array, got dtype <U1"):
        c.predict("x", [poses])  # type: ignore[arg-type]
    with pytest.raises(InputError, match=r"path must be a non-empty list of the grippers' poses, got str"):
        c.predict(a4.initial_shape, "x")  # type: ignore[arg-type]
    with pytest.raises(InputError, match=r"path\[1\] has 1 poses for 2 patches"):
        c.predict(a4.initial_shape, [poses, poses[:1]])
    with pytest.raises(InputError, match=r"desired must be"):
        c.goal_poses(None)  # type: ignore[arg-type]
    np.testing.assert_array_equal(c.predict(a4.initial_shape, [poses]), c.predict(a4.initial_shape, [poses]))


def test_step_limits_that_would_stall_the_planner_are_refused(a4) -> None:
    from shapeservo.predictive import MAX_PATH_STEPS

    p = PredictiveParams()
    for kwargs, key in [
        ({"max_step_rad": 1e-12}, "max_step_rad = 1e-12 rad"),
        ({"max_step_m": 1e-9}, "max_step_m = 1e-09 m"),
    ]:
        with pytest.raises(InputError, match=rf"{key}: an excursion .* more than 10,000 \(it plans every step\)"):
            PredictiveController(a4.model_template, a4.patches, params=PredictiveParams(**kwargs))
    # the smallest steps allowed: an excursion out to the largest tilt and back takes MAX_PATH_STEPS of them
    smallest = PredictiveParams(
        max_step_rad=2 * p.max_tilt_rad / MAX_PATH_STEPS, max_step_m=2 * p.max_pull_m / MAX_PATH_STEPS
    )
    c = PredictiveController(a4.model_template, a4.patches, params=smallest)
    poses = a4.camera_from_ee(a4.q_initial)
    far = poses.copy()
    far[:, 0, 3] += (
        2 * MAX_PATH_STEPS * 10 * smallest.max_step_m
    )  # a leg of 20 x the guard's steps: refused, not listed
    with pytest.raises(InputError, match=r"a planned path takes more than 100,000 steps"):
        c._path(poses, [far])


def test_an_excursion_the_robots_cannot_follow_is_not_chosen(a4) -> None:
    poses = a4.camera_from_ee(a4.q_initial)

    def plan(feasible, step_cost_m=1e-4):  # type: ignore[no-untyped-def]
        params = PredictiveParams(eps_c=0.02, step_cost_m=step_cost_m)
        c = PredictiveController(a4.model_template, a4.patches, params=params, feasible=feasible)
        return c, c.step(a4.initial_shape, a4.desired_shape, poses)

    free, best = plan(None)
    checked: list[list[np.ndarray]] = []
    _, same = plan(lambda path: checked.append(path) or True)
    np.testing.assert_array_equal(same.camera_from_target, best.camera_from_target)  # the check alone changes nothing
    assert len(checked) == 1 and free.infeasible == 0  # the best-scored candidate passed: nothing else was checked
    none, stay = plan(lambda path: False)
    # measured: one even excursion scores better than staying here, and 2 uneven ones (each gripper its own bend)
    assert none.infeasible == 3
    np.testing.assert_allclose(stay.camera_from_target, none.goal_poses(a4.desired_shape), atol=1e-12)  # it stays
    calls: list[int] = []
    uneven, bent = plan(lambda path: calls.append(1) or len(calls) > 1)  # the even one refused: an uneven one
    assert uneven.infeasible == 1 and len(calls) == 2 and uneven._plan.vias
    assert not np.allclose(bent.camera_from_target, best.camera_from_target)
    assert not np.allclose(bent.camera_from_target, none.goal_poses(a4.desired_shape))
    turns = [np.linalg.inv(p) @ v for p, v in zip(poses, uneven._plan.vias[0], strict=True)]
    angles = [np.degrees(np.arccos(np.clip((np.trace(r[:3, :3]) - 1) / 2, -1, 1))) for r in turns]
    assert abs(angles[0] - angles[1]) > 1.0  # the grippers bend by different amplitudes
    # without a cost per step all 15 candidates score better than staying: refusing the best takes the next
    top, first = plan(None, 0.0)
    seen: list[list[np.ndarray]] = []
    second, other = plan(lambda path: seen.append(path) or len(seen) > 1, 0.0)
    assert second.infeasible == 1 and len(seen) == 2
    assert second._plan.cost >= top._plan.cost and second._plan.vias
    assert not np.allclose(other.camera_from_target, first.camera_from_target)  # another excursion


def test_arms_reach_is_the_loop_s_inverse_kinematics_along_the_path(a4) -> None:
    from shapeservo.sim.loop import ArmsReach

    reach = ArmsReach(a4.arms)
    here = a4.camera_from_ee(a4.q_initial)
    far = here.copy()
    far[:, :3, 3] += [0.0, 0.0, 2.0]  # 2 m up: out of a KUKA LWR's reach
    assert reach([far])  # no joint angles yet: every path passes
    reach.qs = list(a4.q_initial)
    assert reach([here, a4.camera_from_ee(a4.q_desired)])
    assert not reach([here, far])
    assert reach.qs == list(a4.q_initial)  # the check leaves the loop's joints alone
