"""RobotSimulator: dynamics, cable tensions, safe state on heartbeat loss, and the link's loss latch end to end."""

import time

import numpy as np
import pytest

from robot import protocol as rp
from robot.link import RobotLink
from robot.settings import RobotSettings
from robot.sim import GRAVITY_M_S2, CableFrame, RobotSimulator, cable_tensions
from tracking import lab


class ManualClock:
    def __init__(self, t=50.0):
        self.t = t

    def __call__(self):
        return self.t


def run(sim, link, clock, seconds, dt=0.005, poll_link=True, each=None):
    """Advance both sides on one manual clock; loopback datagrams are given a moment to land."""
    for _ in range(int(round(seconds / dt))):
        clock.t += dt
        sim.service()
        if poll_link:
            link.poll()
        if each:
            each()
    time.sleep(0.005)
    sim.service()


@pytest.fixture
def pair():
    clock = ManualClock()
    sim = RobotSimulator(clock=clock, start_yaw=0.3)
    link = RobotLink(RobotSettings(port=sim.port), sim.T_world_robot, clock=clock)
    yield sim, link, clock
    link.close()
    sim.stop()


def test_tensions_balance_the_effector_weight_and_stay_above_pretension():
    frame = CableFrame()
    anchors = frame.anchors()
    p = np.array([0.2, -0.1, 1.0])
    force = np.array([0.0, 0.0, frame.effector_mass * GRAVITY_M_S2])
    t = cable_tensions(anchors, p, force, frame.pretension)
    u = (anchors - p) / np.linalg.norm(anchors - p, axis=1, keepdims=True)
    assert np.all(t >= frame.pretension - 1e-9)
    assert np.allclose(u.T @ t, force, atol=1e-6)


def wait_for_state(sim, link, clock, pred, seconds=1.0):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        clock.t += 0.005
        sim.service()
        link.poll()
        if link.state is not None and pred(link.state):
            return True
        time.sleep(0.001)
    return False


def test_hands_lift_the_crate_onto_the_high_shelf_and_pose_matches_world(pair):
    sim, link, clock = pair
    assert wait_for_state(sim, link, clock, lambda s: True)
    start = link.effector_pose_world()[:3, 3]
    assert np.allclose(start, sim.effector_world(), atol=1e-4)
    assert link.send_haptics()
    target = np.array([*lab.SHELF.centre, lab.SHELF_HEIGHT + lab.HANDLE_HEIGHT + 0.1])   # just above the lab's 1.30 m shelf
    sim.set_hand(True, target)
    run(sim, link, clock, 2.0)
    p = link.effector_pose_world()[:3, 3]
    # held below the hands by the simulated weight: sag = m g / k
    assert np.allclose(p, target - [0, 0, 5.0 * GRAVITY_M_S2 / 800.0], atol=0.01)
    assert link.state.grasped and len(link.state.tensions) == 8
    sim.set_hand(False, target)
    run(sim, link, clock, 1.5)
    p = link.effector_pose_world()[:3, 3]
    # resting on the shelf: the effector point is the handle midpoint, HANDLE_HEIGHT above the crate's bottom
    assert p[2] == pytest.approx(lab.SHELF_HEIGHT + CableFrame().handle_height, abs=0.01)
    assert link.state.state is rp.RobotState.READY


def test_heartbeat_loss_sends_the_robot_to_its_safe_state(pair):
    sim, link, clock = pair
    assert wait_for_state(sim, link, clock, lambda s: s.haptics_active)
    sim.set_hand(True, np.array([-0.3, 0.65, 1.2]))
    run(sim, link, clock, 0.2)
    # the app freezes: no more heartbeats; the robot goes safe and brakes
    run(sim, link, clock, 0.5, poll_link=False)
    assert sim.fault is rp.Fault.HEARTBEAT_LOST and not sim.rendering
    held = sim.effector_world()
    run(sim, link, clock, 0.5, poll_link=False)
    assert np.linalg.norm(sim.effector_world() - held) < 0.02      # braked and held, the hand no longer pulls
    # the app comes back: state reports the fault until a reset
    assert wait_for_state(sim, link, clock, lambda s: s.state is rp.RobotState.FAULT)
    assert link.rearm()
    assert wait_for_state(sim, link, clock, lambda s: s.fault is rp.Fault.NONE)


def test_no_force_command_reaches_the_robot_after_the_link_is_lost(pair):
    sim, link, clock = pair
    assert wait_for_state(sim, link, clock, lambda s: True)
    sim.mute = True          # robot → app direction cut; app → robot still delivered
    sent = []
    run(sim, link, clock, 1.0, each=lambda: sent.append(link.send_haptics()))
    assert link.lost and any(sent) and not all(sent)
    lost_at = link.lost_time
    haptics_after = [t for t, kind in sim.received if kind is rp.MessageType.HAPTICS and t > lost_at]
    assert haptics_after == []
    assert any(kind is rp.MessageType.GO_SAFE for t, kind in sim.received if t >= lost_at)
    assert sim.fault is rp.Fault.GO_SAFE_REQUESTED


def test_bad_datagrams_to_the_simulator_are_counted_not_fatal(pair):
    import socket

    sim, link, clock = pair
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for junk in (b"", b"RV\x01", bytes(100), rp.encode(rp.HeartbeatMessage(), 1)[:-1] + b"\x00"):
        s.sendto(junk, ("127.0.0.1", sim.port))
    s.close()
    time.sleep(0.01)
    sim.service()
    assert sim.bad_packets == 4
    assert wait_for_state(sim, link, clock, lambda st: True)


def test_state_rate_is_at_least_100_hz_of_simulated_time(pair):
    sim, link, clock = pair
    assert wait_for_state(sim, link, clock, lambda s: True)
    before = link.received
    run(sim, link, clock, 0.5, dt=0.001)
    wait_for_state(sim, link, clock, lambda s: True, seconds=0.05)
    assert link.received - before >= 0.5 * 100        # 200 Hz nominal, protocol minimum 100 Hz


def test_simulator_runs_in_its_own_thread():
    sim = RobotSimulator().start()
    link = RobotLink(RobotSettings(port=sim.port), sim.T_world_robot, clock=time.monotonic)
    try:
        deadline = time.monotonic() + 2.0
        while link.received < 5 and time.monotonic() < deadline:
            link.poll()
            time.sleep(0.005)
        assert link.received >= 5 and link.state.state in (rp.RobotState.READY, rp.RobotState.MOVING)
    finally:
        link.close()
        sim.stop()


def test_hand_input_packets_drive_the_effector(pair):
    sim, link, clock = pair
    assert wait_for_state(sim, link, clock, lambda s: s.haptics_active)
    target = np.array([0.0, 0.3, 1.0])                       # world
    run(sim, link, clock, 1.5, each=lambda: link.send_hand_input(True, target, stiffness=1500.0))
    assert link.state.grasped
    sag = 5.0 * GRAVITY_M_S2 / 1500.0
    assert np.allclose(link.effector_pose_world()[:3, 3], target - [0, 0, sag], atol=0.01)


def test_default_robot_starts_resting_on_the_lab_table_and_renders_the_lab_supports():
    sim = RobotSimulator()
    try:
        assert sim.settings.shelves == tuple(s.as_shelf() for s in lab.SUPPORTS)
        table = lab.support(lab.CRATE_SPOTS["table_front"].surface)
        p = sim.effector_world()
        assert table.contains(p[:2]) and p[2] == pytest.approx(table.height + lab.HANDLE_HEIGHT)
        np.testing.assert_allclose(np.sort(sim.anchors, axis=0), np.sort(lab.winch_exits(), axis=0))
        sim._last_heartbeat = sim._now = 0.0   # heartbeats fresh: forces rendered (the configured shelves, world frame)
        for _ in range(500):   # 0.5 s of physics with no hands: the crate stays on the table
            sim.step()
        assert sim.effector_world()[2] == pytest.approx(table.height + lab.HANDLE_HEIGHT, abs=0.005)
    finally:
        sim.stop()


def test_the_crate_turns_with_the_hands_that_hold_it():
    clock = ManualClock()
    target = np.array(lab.CRATE_SPOTS["table_front"].handle_point)
    yaw = np.radians(lab.CRATE_SPOTS["table_front"].yaw_deg)
    sim = RobotSimulator(clock=clock, start_yaw=0.3, start_position=tuple(target), hand_source=lambda t: (True, target, yaw))
    link = RobotLink(RobotSettings(port=sim.port), sim.T_world_robot, clock=clock)
    try:
        assert wait_for_state(sim, link, clock, lambda s: True)
        assert link.send_haptics()
        run(sim, link, clock, 0.3)
        R = link.effector_pose_world()[:3, :3]
        np.testing.assert_allclose(R, [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]], atol=1e-5)
    finally:
        link.close()
        sim.stop()
