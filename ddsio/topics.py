"""DDS topic names of PX4's uXRCE-DDS bridge: the naming rule, and choosing among discovered names.

PX4's rule (``generate_topic_name()`` in ``src/modules/uxrce_dds_client/utilities.hpp`` @69e96d9):
``rt/[<namespace>/]fmu/(in|out)/<base>[_v<N>]``, the ``_v<N>`` suffix only when the .msg's
``MESSAGE_VERSION`` is non-zero. The namespace is ``uxrce_dds_client start -n <ns>`` (or
``PX4_UXRCE_DDS_NS`` in SITL).

Suffixes change between releases and even on main, so the companion does not compute the names
it talks to: it lists the topics the other participants publish and subscribe and picks the one
matching ``^rt/(<ns>/)?fmu/(in|out)/<base>(_v\\d+)?$`` (:func:`choose_topic`). The layout still comes
from the configured release, and a discovered suffix that disagrees with it is an error
(:class:`~ddsio.errors.TopicVersionMismatchError`): a wrong layout would decode as garbage, never
as a match failure, since the agent sends no type information.

Everything here is pure; the DDS side (the builtin DCPSPublication/DCPSSubscription readers) is in
:mod:`ddsio.participant`.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass

from ddsio.errors import DdsConfigError, TopicVersionMismatchError
from ddsio.px4_msgs import TOPIC_DIRECTIONS

__all__ = [
    "TopicMatch",
    "choose_topic",
    "match_topics",
    "topic_name",
    "topic_pattern",
    "validate_namespace",
]

_NAMESPACE = re.compile(r"[A-Za-z0-9_]+(/[A-Za-z0-9_]+)*")
_BASE = re.compile(r"[a-z0-9_]+")


@dataclass(frozen=True, slots=True)
class TopicMatch:
    """A discovered topic name that fits a base topic.

    Attributes
    ----------
    name : str
        The DDS topic name, e.g. ``rt/fmu/out/vehicle_status_v1``.
    version : int
        The message version its suffix names (0: no suffix).
    """

    name: str
    version: int


def validate_namespace(namespace: str) -> str:
    """``namespace`` without surrounding slashes; "" is no namespace.

    Raises
    ------
    DdsConfigError
        If it holds anything but ``[A-Za-z0-9_]`` segments separated by single slashes.
    """
    stripped = namespace.strip("/")
    if stripped and not _NAMESPACE.fullmatch(stripped):
        raise DdsConfigError(f"namespace {namespace!r}: use letters, digits, '_' and '/' between segments")
    return stripped


def _direction(base: str) -> str:
    try:
        return TOPIC_DIRECTIONS[base]
    except KeyError:
        raise DdsConfigError(f"topic base {base!r} is not one ddsio knows; known: "
                             f"{', '.join(sorted(TOPIC_DIRECTIONS))}") from None


def topic_name(base: str, version: int, namespace: str = "") -> str:
    """The name PX4 gives a topic: ``rt/[<ns>/]fmu/<in|out>/<base>[_v<version>]``.

    Parameters
    ----------
    base : str
        Base topic, e.g. ``"vehicle_status"`` (its direction is :data:`~ddsio.px4_msgs.TOPIC_DIRECTIONS`).
    version : int
        ``MESSAGE_VERSION`` of the .msg (0: no suffix).
    namespace : str
        PX4's ``-n`` namespace, "" for none.

    Examples
    --------
    >>> topic_name("vehicle_status", 1)
    'rt/fmu/out/vehicle_status_v1'
    >>> topic_name("actuator_motors", 0, "uav1")
    'rt/uav1/fmu/in/actuator_motors'
    """
    ns = validate_namespace(namespace)
    suffix = f"_v{version}" if version else ""
    prefix = f"rt/{ns}/" if ns else "rt/"
    return f"{prefix}fmu/{_direction(base)}/{base}{suffix}"


def topic_pattern(base: str, namespace: str = "") -> re.Pattern[str]:
    """``^rt/(<ns>/)?fmu/<in|out>/<base>(_v\\d+)?$``, with the namespace required when one is set."""
    ns = validate_namespace(namespace)
    if not _BASE.fullmatch(base):
        raise DdsConfigError(f"topic base {base!r}: use lower-case letters, digits and '_'")
    prefix = f"rt/{re.escape(ns)}/" if ns else "rt/"
    return re.compile(f"^{prefix}fmu/{_direction(base)}/{re.escape(base)}(?:_v(\\d+))?$")


def match_topics(names: Iterable[str], base: str, namespace: str = "") -> list[TopicMatch]:
    """The names among ``names`` that fit ``base`` (sorted, duplicates dropped)."""
    pattern = topic_pattern(base, namespace)
    found = {}
    for name in names:
        hit = pattern.match(name)
        if hit:
            found[name] = TopicMatch(name, int(hit.group(1) or 0))
    return [found[name] for name in sorted(found)]


def choose_topic(matches: Iterable[TopicMatch], base: str, version: int, release: str) -> TopicMatch:
    """The match carrying ``version``; a peer may offer several (a ROS 2 translation node does).

    Raises
    ------
    TopicVersionMismatchError
        If no match carries ``version`` (naming what was found and the release's version).
    ValueError
        If ``matches`` is empty (callers wait for a match first).
    """
    candidates = list(matches)
    if not candidates:
        raise ValueError(f"no discovered topic to choose from for {base!r}")
    for match in candidates:
        if match.version == version:
            return match
    found = ", ".join(f"{m.name} (v{m.version})" for m in candidates)
    raise TopicVersionMismatchError(
        f"topic {base}: the peer offers {found} but release {release} uses message version {version}; "
        f"set the release the firmware runs")
