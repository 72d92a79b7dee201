"""PX4's topic-name rule and the choice among discovered names (pure functions, no DDS)."""

from __future__ import annotations

import pytest

from ddsio.errors import DdsConfigError, TopicVersionMismatchError
from ddsio.px4_msgs import RELEASES, message_types
from ddsio.topics import TopicMatch, choose_topic, match_topics, topic_name, validate_namespace


@pytest.mark.parametrize(("base", "version", "namespace", "expected"), [
    ("actuator_motors", 0, "", "rt/fmu/in/actuator_motors"),
    ("vehicle_status", 1, "", "rt/fmu/out/vehicle_status_v1"),
    ("vehicle_status", 4, "uav_1", "rt/uav_1/fmu/out/vehicle_status_v4"),
    ("offboard_control_mode", 0, "/fleet/uav2/", "rt/fleet/uav2/fmu/in/offboard_control_mode"),
])
def test_topic_name_follows_px4s_rule(base, version, namespace, expected):
    assert topic_name(base, version, namespace) == expected


@pytest.mark.parametrize("release", RELEASES)
def test_release_names_carry_a_suffix_only_for_nonzero_versions(release):
    for base, (_cls, version) in message_types(release).items():
        assert topic_name(base, version).endswith(f"_v{version}" if version else base)


def test_match_keeps_only_this_base_direction_and_namespace():
    names = ["rt/fmu/out/vehicle_status_v1", "rt/fmu/out/vehicle_status_v4", "rt/fmu/out/vehicle_status_flags",
             "rt/fmu/in/vehicle_status", "rt/uav1/fmu/out/vehicle_status_v1", "rt/fmu/out/vehicle_status_v1",
             "DCPSPublication"]
    assert match_topics(names, "vehicle_status") == [TopicMatch("rt/fmu/out/vehicle_status_v1", 1),
                                                     TopicMatch("rt/fmu/out/vehicle_status_v4", 4)]
    assert match_topics(names, "vehicle_status", "uav1") == [TopicMatch("rt/uav1/fmu/out/vehicle_status_v1", 1)]
    assert match_topics(["rt/fmu/in/actuator_motors"], "actuator_motors") == [
        TopicMatch("rt/fmu/in/actuator_motors", 0)]


def test_choose_picks_the_releases_version_among_several():
    matches = [TopicMatch("rt/fmu/out/vehicle_status_v1", 1), TopicMatch("rt/fmu/out/vehicle_status_v4", 4)]
    assert choose_topic(matches, "vehicle_status", 4, "1.18").name == "rt/fmu/out/vehicle_status_v4"


def test_a_version_the_release_does_not_use_is_named():
    with pytest.raises(TopicVersionMismatchError,
                       match=r"vehicle_status: the peer offers rt/fmu/out/vehicle_status_v5 \(v5\) but release "
                             r"1\.18 uses message version 4"):
        choose_topic([TopicMatch("rt/fmu/out/vehicle_status_v5", 5)], "vehicle_status", 4, "1.18")


@pytest.mark.parametrize(("call", "message"), [
    (lambda: topic_name("motor_speeds", 0), r"topic base 'motor_speeds' is not one ddsio knows"),
    (lambda: validate_namespace("uav 1"), r"namespace 'uav 1': use letters, digits"),
    (lambda: validate_namespace("a//b"), r"namespace 'a//b'"),
])
def test_bad_names_are_named(call, message):
    with pytest.raises(DdsConfigError, match=message):
        call()
