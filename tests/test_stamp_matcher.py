"""The policy's stamp matcher (regolith_policy.matching) without DDS: a tick's joint state, ee_pose and
depth images make one observation; repeated poses get the command already sent."""

from __future__ import annotations

from regolith_policy.matching import StampMatcher

P = 20_000_000  # 50 Hz
S = 4_000_000  # a 250 Hz joint state between ticks


def test_exact_ticks_match_state_and_pose_of_the_same_tick_in_either_order():
    m = StampMatcher(P)
    assert not m.add_state(P + S, "off-tick") and not m.add_pose(P + S, "off-tick")
    assert m.add_state(P, "s1") and m.take(P) is None  # the pose is missing
    assert m.add_pose(P, "p1") and m.take(P) == ("s1", "p1", None)
    assert m.take(P) is None  # taken once
    assert m.add_pose(2 * P, "p2") and m.take(2 * P) is None and m.add_state(2 * P, "s2")
    assert m.take(2 * P) == ("s2", "p2", None)


def test_taking_a_tick_drops_older_inputs_still_waiting():
    m = StampMatcher(P)
    m.add_state(P, "s1")  # its pose never comes
    m.add_pose(2 * P, "p2-early")
    m.add_state(3 * P, "s3")
    m.add_pose(3 * P, "p3")
    assert m.take(3 * P) == ("s3", "p3", None)
    m.add_pose(P, "p1-late")
    assert m.take(P) is None and m.take(2 * P) is None


def test_a_repeated_pose_gets_the_command_already_sent_the_latest_eight():
    m = StampMatcher(P)
    for k in range(1, 11):
        m.add_state(k * P, f"s{k}")
        m.add_pose(k * P, f"p{k}")
        assert m.take(k * P) is not None
        m.sent(k * P, f"cmd{k}")
    assert m.sent_for(10 * P) == "cmd10" and m.sent_for(3 * P) == "cmd3" and m.sent_for(2 * P) is None
    assert not m.add_pose(10 * P, "again")  # answered already: not a new observation
    m.new_episode(9 * P)  # a restarted simulator reuses stamps: those of its episode's start on are forgotten
    assert m.sent_for(10 * P) is None and m.sent_for(8 * P) == "cmd8" and m.add_pose(10 * P, "new run")
    m.new_episode()  # all
    assert m.sent_for(8 * P) is None


def test_without_exact_ticks_the_first_state_at_or_after_each_tick_counts():
    m = StampMatcher(P, exact_ticks=False)
    assert m.add_state(3, "s") and m.add_pose(3, "p") and m.take(3) == ("s", "p", None)
    assert not m.is_tick(3 + P - 1) and m.is_tick(3 + P)
    assert not m.add_state(P, "early") and m.add_state(3 + P + 7, "next")


def test_depth_images_of_the_tick_or_without_exact_ticks_the_newest_not_newer():
    m = StampMatcher(P, image_keys=("depth0", "depth1"))
    m.add_state(P, "s")
    m.add_pose(P, "p")
    assert m.add_image("depth0", P, "d0") == [P] and m.take(P) is None  # depth1 missing
    assert m.add_image("depth1", P - S, "old") == [P] and m.take(P) is None  # not the tick's
    m.add_image("depth1", P, "d1")
    assert m.take(P) == ("s", "p", {"depth0": "d0", "depth1": "d1"})

    m = StampMatcher(P, exact_ticks=False, image_keys=("depth0",))
    m.add_state(P + 3, "s")
    m.add_pose(P + 3, "p")
    m.add_image("depth0", P + 5, "newer")
    assert m.take(P + 3) is None
    m.add_image("depth0", P - 1, "older")
    assert m.take(P + 3) == ("s", "p", {"depth0": "older"})


def test_images_kept_are_the_newest_sixteen():
    m = StampMatcher(P, image_keys=("depth0",))
    for k in range(20):
        m.add_image("depth0", k * P, k)
    m.add_state(3 * P, "s")
    m.add_pose(3 * P, "p")
    assert m.take(3 * P) is None  # dropped (only ticks 4..19 are kept)
    m.add_state(4 * P, "s")
    m.add_pose(4 * P, "p")
    assert m.take(4 * P) == ("s", "p", {"depth0": 4})
