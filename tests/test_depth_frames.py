"""The depth camera's frame schedule without DDS or threads (regolith_sim.depth_frames.FrameSchedule):
which joint state gets a frame, which cloud it shows, the wait for that cloud, resends; and the node's
message conversions (regolith_sim.nodes.camera_messages) against their readers."""

from __future__ import annotations

import numpy as np
import pytest

from regolith_sim.depth_frames import FrameSchedule

T0 = 5_000_000_000
DT = 4_000_000  # 250 Hz joint states


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def _due(schedule, stamps):
    out = []
    for t in stamps:
        if schedule.state(t, f"q{t}"):
            out.append(t)
            assert schedule.take() == (t, f"q{t}")
    return out


def test_a_frame_per_period_crossing_and_every_state_at_rate_0():
    states = [T0 + k * DT for k in range(12)]  # 5.000 ... 5.044 s
    # 50 Hz: the first state, then the first at or past each multiple of 20 ms
    assert _due(FrameSchedule(50.0), states) == [T0, T0 + 5 * DT, T0 + 10 * DT]
    assert _due(FrameSchedule(50.0), [T0 + 2 * DT, T0 + 4 * DT, T0 + 6 * DT]) == [T0 + 2 * DT, T0 + 6 * DT]
    assert _due(FrameSchedule(0.0), states) == states
    assert FrameSchedule(50.0).period_ns == 20_000_000 and FrameSchedule(0.0).period_ns == 0


def test_an_unrendered_frame_is_replaced_and_time_going_back_starts_over():
    s = FrameSchedule(50.0)
    assert s.state(T0, "a") and s.state(T0 + 5 * DT, "b")  # the first not taken yet: skipped
    assert s.skipped == 1 and s.take() == (T0 + 5 * DT, "b") and s.take() is None
    assert not s.state(T0 + 6 * DT, "c")
    assert s.state(T0 - DT, "restart")  # time went back (a restarted simulator, a replay): due again
    assert s.take() == (T0 - DT, "restart") and s.skipped == 1


def test_the_newest_cloud_not_newer_than_the_state():
    s = FrameSchedule(50.0, history=3)
    assert s.cloud_for(T0) is None and not s.cloud_known(T0)
    for k in (0, 5, 10):
        s.cloud(T0 + k * DT, f"c{k}")
    assert s.cloud_for(T0 + 7 * DT) == "c5" and s.cloud_for(T0 + 10 * DT) == "c10" and s.cloud_for(T0 - 1) is None
    assert s.cloud_known(T0 + 10 * DT) and not s.cloud_known(T0 + 11 * DT)
    s.cloud(T0 + 15 * DT, "c15")  # history of 3: the oldest goes
    assert s.cloud_for(T0 + 2 * DT) is None and s.cloud_for(T0 + 15 * DT) == "c15"
    s.cloud(T0, "again")  # time went back: the old clouds belong to another run
    assert s.cloud_for(T0 + 15 * DT) == "again"


def test_a_new_episode_drops_older_clouds_and_gets_a_frame_at_its_start():
    s = FrameSchedule(50.0)
    s.cloud(T0, "old")
    _due(s, [T0, T0 + DT])
    start = T0 + 2 * DT  # not a period crossing: due only because the episode starts there
    s.cloud(start, "new")
    s.episode(start)
    assert s.cloud_for(start + DT) == "new" and s.cloud_for(start - 1) is None
    assert _due(s, [start, start + DT]) == [start]
    # an episode announced after its first state came (a late latched message) leaves the schedule alone
    s.episode(start)
    assert _due(s, [start + 2 * DT]) == []


def test_the_wait_for_a_cloud_and_the_missing_one():
    clock = Clock()
    s = FrameSchedule(50.0, cloud_wait=0.5, clock=clock)
    s.cloud(T0 - DT, "older")
    since = clock()
    assert s.wait_left(T0, since) == 0.5  # only an older cloud: it may still come
    clock.now += 0.2
    assert s.wait_left(T0, since) == pytest.approx(0.3)
    s.cloud(T0 + DT, "later")  # a later one came: the state's cloud (the newest not newer) is known
    assert s.wait_left(T0, since) == 0.0 and not s.missing(T0) and s.cloud_for(T0) == "older"
    clock.now += 1.0
    assert s.wait_left(T0 + 2 * DT, since) == 0.0  # waited long enough
    assert s.missing(T0 + 2 * DT) and s.missing_clouds == 1
    no_wait = FrameSchedule(50.0)
    assert no_wait.wait_left(T0, 0.0) == 0.0 and not no_wait.missing(T0)


def test_the_newest_frame_goes_again_when_the_states_stop():
    clock = Clock()
    s = FrameSchedule(50.0, resend_period=1.0, clock=clock)
    clock.now += 5.0
    assert not s.resend_due()  # no frame yet
    assert s.published("frame 1") == 1 and s.published("frame 2") == 2 and s.last_frame == "frame 2"
    assert s.resend_due()
    s.was_resent()
    assert not s.resend_due() and s.resent == 1
    clock.now += 1.01
    assert s.resend_due()
    s.state(T0, "q")  # a state came: the graph moves, no resend
    assert not s.resend_due()
    assert not FrameSchedule(50.0, resend_period=0.0, clock=clock).resend_due()


def test_camera_messages_read_back():
    from regolith_policy.nodes.messages import depth_image as read_depth
    from regolith_sim.nodes.camera_messages import camera_info, depth_image, heightfield_from_msg
    from regolith_sim.nodes.conversions import heightfield_msg
    from regolith_sim.render import default_cameras
    from regolith_sim.render.camera import Camera

    depth = np.array([[0.5, np.inf], [-np.inf, np.nan]], dtype=np.float32)
    msg = depth_image(depth, _stamp(), "camera_front_optical_frame")
    assert np.array_equal(read_depth(msg), depth, equal_nan=True) and msg.header.frame_id.startswith("camera_")
    heights = np.arange(12, dtype=np.float32).reshape(3, 4) * 0.01
    field = heightfield_from_msg(heightfield_msg((0.2, -0.3), 0.05, heights, _stamp(), "world"))
    assert np.array_equal(field.heights, heights) and field.origin == pytest.approx((0.2, -0.3))
    bad = heightfield_msg((0.0, 0.0), 0.05, heights, _stamp(), "world")
    bad.heights = bad.heights[:-1]
    with pytest.raises(ValueError, match="3 x 4|4 x 3"):
        heightfield_from_msg(bad)
    camera = Camera(default_cameras()[0])
    info = camera_info(camera, _stamp())
    assert (info.width, info.height, info.header.frame_id) == (camera.width, camera.height, camera.frame_id)
    assert np.allclose(np.reshape(info.k, (3, 3)), camera.K)


def _stamp():
    from builtin_interfaces.msg import Time
    return Time(sec=5, nanosec=4_000_000)
