"""The MIKASA oracle's families: dispatch, geometry helpers and phase logic on synthetic privileged frames.

Only the last test builds a real env (TakeItBack, ~25 steps); the rest need numpy alone.
"""

from __future__ import annotations

import numpy as np
import pytest
from memarena.policies.actors.oracle_mikasa import (
    MikasaOracle,
    ee_action,
    family_of,
    forward_tilt,
    wrap,
    yaw_of,
)
from sims import needs_mikasa

from memarena.episode import ActionSpec, EpisodeKey, Frame
from memarena.errors import UsageError
from memarena.registry import SUITES

DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # the Panda TCP pointing down, x axis along world x


def _oracle(task: str) -> MikasaOracle:
    o = MikasaOracle(SUITES.get("mikasa-vla"))
    o.reset(EpisodeKey("mikasa-vla", task, 0, 1), "", ActionSpec(7, "pd_ee_delta_pose"))
    return o


def _act(o: MikasaOracle, privileged: dict) -> np.ndarray:
    frame = Frame(step=0, t=0.0, history_image=np.zeros((1, 1, 3), np.uint8), privileged=privileged)
    action = o.act(None, frame)
    assert action.shape == (1, 7) and np.all(np.abs(action) <= 1.0)
    return action[0]


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


@pytest.mark.parametrize("task, family", [
    ("RememberColor3-VLA-v0", "touch"), ("InterceptMedium-VLA-v0", "intercept"),
    ("InterceptGrabSlow-VLA-v0", "grab"), ("RotateStrictPosNeg-VLA-v0", "rotate"),
    ("TakeItBack-VLA-v0", "takeback"), ("ChainOfColors7-Long-VLA-v0", "colors"),
    ("SeqOfColors3-VLA-v0", "colors"), ("BunchOfColors5-VLA-v0", "colors"), ("ShellGameTouch-VLA-v0", None),
])
def test_family_dispatch(task, family):
    assert family_of(task) == family


def test_unsupported_family_is_a_usage_error_naming_the_supported_ones():
    with pytest.raises(UsageError, match="TakeItBack"):
        _oracle("ShellGameTouch-VLA-v0")


def test_geometry_helpers():
    assert yaw_of(_yaw_quat(0.7)) == pytest.approx(0.7)
    assert yaw_of(DOWN) == pytest.approx(0.0)
    assert wrap(3.0, np.pi) == pytest.approx(3.0 - np.pi) and wrap(-4.0) == pytest.approx(-4.0 + 2 * np.pi)
    assert forward_tilt(DOWN) == pytest.approx(0.0, abs=1e-9)
    tilted = np.array([0.0, np.cos(0.2), 0.0, np.sin(0.2)])  # DOWN turned 0.4 rad about its own y axis
    assert forward_tilt(tilted) == pytest.approx(0.4)
    a = ee_action(np.array([0.0, 0.0, 0.2, *DOWN]), np.array([0.01, 0.0, 0.2]), world_yaw_rate=0.05)
    assert a[0] == pytest.approx(0.1) and a[5] == pytest.approx(-0.5)  # the TCP's z points down


def test_colors_follow_the_env_target_then_press_and_lift():
    o = _oracle("SeqOfColors3-VLA-v0")
    tcp = np.array([0.0, 0.0, 0.30, *DOWN])
    base = {"tcp_pose": tcp, "actors": {}, "velocities": {}, "oracle_info": np.array([1, 2, 0])}
    idle = _act(o, {**base, "state": {"obj_to_goal_pos": np.zeros(3)}})
    assert np.allclose(idle[:6], 0.0)
    # low beside a touched cube, the next one 20 cm away: rise first, not straight through the other cubes
    low_tcp = np.array([0.0, 0.0, 0.065, *DOWN])
    far = _act(o, {**base, "tcp_pose": low_tcp,
                   "state": {"obj_to_goal_pos": np.array([0.2, 0.0, -0.02]), "button_pressable": False}})
    assert far[2] > 0.3 and 0 < far[0] < 0.7  # sideways at a third of the distance while rising
    # right above it: come straight down
    above = _act(o, {**base, "state": {"obj_to_goal_pos": np.array([0.002, 0.0, -0.25])}})
    assert above[2] == pytest.approx(-1.0) and abs(above[0]) < 0.1
    # the button: press down to under its top, then lift 10 cm and hold
    state = {"obj_to_goal_pos": np.array([0.0, 0.0, -0.20]), "button_pressable": True, "button_top_z": 0.09,
             "pending_press": False, "button_pressed": False}
    assert _act(o, {**base, "state": state})[2] < -0.5
    low = np.array([0.0, 0.0, 0.105, *DOWN])
    lift = _act(o, {**base, "tcp_pose": low, "state": {**state, "pending_press": True, "press_start_tcp_z": 0.105}})
    assert o._phase == "lift" and lift[2] > 0.5
    high = np.array([0.0, 0.0, 0.22, *DOWN])
    _act(o, {**base, "tcp_pose": high, "state": {**state, "pending_press": True}})
    assert o._phase == "done"


def test_takeback_grasps_carries_to_the_goal_then_back():
    o = _oracle("TakeItBack-VLA-v0")
    cube = np.array([0.0, -0.1, 0.02, 1.0, 0, 0, 0])
    actors = {"cube": cube, "goal_region": np.array([0.22, 0.0, 1000.0, 1, 0, 0, 0]),
              "changed_goal_region": np.array([0.22, 0.0, 0.001, 1, 0, 0, 0])}
    p = {"actors": actors, "velocities": {}, "oracle_info": np.array([0.0, -0.1, 0.001]),
         "state": {"goal_reached_status": False}}
    first = _act(o, {**p, "tcp_pose": np.array([0.0, -0.1, 0.3, *DOWN])})
    assert first[6] == 1.0 and o._phase == "descend"  # open, straight above the cube
    _act(o, {**p, "tcp_pose": np.array([0.0, -0.1, 0.025, *DOWN])})
    assert o._phase == "close"
    for _ in range(o.CLOSE_STEPS):
        closing = _act(o, {**p, "tcp_pose": np.array([0.0, -0.1, 0.02, *DOWN])})
    assert closing[6] == -1.0 and o._phase == "grasped"
    carry = _act(o, {**p, "tcp_pose": np.array([0.0, -0.1, 0.02, *DOWN])})
    assert o._phase == "to_goal" and carry[0] > 0.5 and carry[1] > 0.5 and carry[4] > 0  # tilt forward
    held = {**actors, "cube": np.array([0.2, 0.0, 0.15, 1.0, 0, 0, 0])}
    back = _act(o, {**p, "actors": held, "tcp_pose": np.array([0.2, 0.0, 0.15, *DOWN]),
                    "state": {"goal_reached_status": True}})
    assert o._phase == "return" and back[0] < -0.5


def test_rotate_turns_the_wrist_by_the_remaining_error_once_grasped():
    o = _oracle("RotateLenientPos-VLA-v0")
    peg = np.array([0.0, 0.0, 0.025, *_yaw_quat(0.3)])
    p = {"actors": {"peg": peg}, "velocities": {}, "state": {}}
    # the wrist already heads for its final yaw while approaching (target 0.2 rad: a grasp within the skew)
    a = _act(o, {**p, "oracle_info": np.array(0.2), "tcp_pose": np.array([0.0, 0.0, 0.3, *DOWN])})
    assert a[5] < 0 and o._phase == "approach"  # world yaw + is rz -
    o._phase, o._hold = "grasped", np.array([0.0, 0.0, 0.025])
    turn = _act(o, {**p, "oracle_info": np.array(0.5), "tcp_pose": np.array([0.0, 0.0, 0.025, *DOWN])})
    assert o._phase == "turn" and turn[5] == pytest.approx(-1.0) and turn[6] == -1.0
    _act(o, {**p, "oracle_info": np.array(0.01), "tcp_pose": np.array([0.0, 0.0, 0.025, *DOWN])})
    assert o._phase == "settle"


def test_grab_comes_down_over_the_ball_then_closes_and_stops():
    o = _oracle("InterceptGrabSlow-VLA-v0")
    ball = np.array([0.0, -0.3, 0.02, 1, 0, 0, 0])
    p = {"actors": {"ball": ball}, "velocities": {"ball": np.array([0.0, 0.4, 0.0])}, "state": {},
         "oracle_info": np.array([0.0, 0.4, 0.0])}
    chase = _act(o, {**p, "tcp_pose": np.array([0.0, 0.0, 0.3, *DOWN])})
    assert chase[1] < 0 and chase[6] == 1.0
    _act(o, {**p, "tcp_pose": np.array([0.0, -0.3, 0.025, *DOWN])})
    assert o._phase == "close"
    for _ in range(o.CLOSE_STEPS):
        a = _act(o, {**p, "tcp_pose": np.array([0.0, -0.3, 0.02, *DOWN])})
    assert o._phase == "stop" and a[6] == -1.0


@needs_mikasa
def test_oracle_takes_the_cube_there_and_back_on_a_real_env(tmp_path):
    from memarena.run import results
    from memarena.run.runner import RunConfig, run

    summary = run(RunConfig(suite="mikasa-vla", actor="oracle", tasks=("TakeItBack-VLA-v0",), episodes=1,
                            output=tmp_path))
    row = results.read_run(summary.run_dir)[0].iloc[0]
    assert row["status"] == results.STATUS_OK and bool(row["success"]) and row["steps"] < 60


def test_intercept_slow_and_fast_catch_and_carry_while_medium_still_pushes():
    assert not _oracle("InterceptMedium-VLA-v0")._carry
    o = _oracle("InterceptSlow-VLA-v0")
    assert o._carry and _oracle("InterceptFast-VLA-v0")._carry
    ball = np.array([-0.2, -0.3, 0.02, 1, 0, 0, 0])
    p = {"actors": {"ball": ball, "goal_region": np.array([0.0, 0.1, 0.001, 1, 0, 0, 0])},
         "velocities": {"ball": np.zeros(3)}, "state": {}, "oracle_info": np.zeros(3)}
    assert _act(o, {**p, "tcp_pose": np.array([0.0, 0.0, 0.3, *DOWN])})[6] == 1.0  # open, chasing
    o._phase = "stop"
    carry = _act(o, {**p, "tcp_pose": np.array([-0.2, -0.3, 0.02, *DOWN])})
    assert carry[0] > 0.5 and carry[1] > 0.5 and carry[6] == -1.0
