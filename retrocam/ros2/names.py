"""ROS 2 names: checking node names, namespaces and topic names, and qualifying topics.

The rules are ROS 2's (the "Topic and Service name" design article, as the
rmw validators apply them):

- A node name is letters, digits and ``_``, not starting with a digit, at most
  255 characters.
- A namespace is ``/`` or ``/``-separated tokens starting with ``/``; a token
  is letters, digits and ``_``, not starting with a digit; no empty token, no
  trailing ``/``.
- A topic name is absolute (``/tf``), relative to the node's namespace
  (``markers`` in ``/robot1`` is ``/robot1/markers``) or private (``~/status``
  is ``/<namespace>/<node>/status``). The fully qualified name obeys the
  namespace rules and has at most 247 characters; a namespace at most 245.

Substitutions such as ``{node}`` are not supported. Every check raises
``ConfigError`` with one line saying what is wrong with which name.

No zenoh import here: the configuration checks these names (and Zenoh key prefixes,
``key_prefix``) anywhere, the transport's options included.
"""

from __future__ import annotations

import re

from ..errors import ConfigError

NODE_NAME_MAX = 255
TOPIC_NAME_MAX = 247  # 255 minus the 8 characters DDS implementations prepend ("rt/" ...)
#: rmw's RMW_NAMESPACE_MAX_LENGTH: room is left for the shortest topic in it, ``/x``.
NAMESPACE_MAX = TOPIC_NAME_MAX - 2

_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def node_name_problem(name: str) -> str | None:
    """Check: a ROS 2 node name: letters, digits, _."""
    if not name:
        return "must not be empty"
    if len(name) > NODE_NAME_MAX:
        return f"must have at most {NODE_NAME_MAX} characters"
    if not _TOKEN.match(name):
        return "must be letters, digits and '_', not starting with a digit"
    return None


def _absolute_problem(name: str, what: str) -> str | None:
    if not name.startswith("/"):
        return f"{what} must start with '/'"
    if name == "/":
        return None
    if name.endswith("/"):
        return f"{what} must not end with '/'"
    for token in name[1:].split("/"):
        if not token:
            return f"{what} must not contain '//'"
        if not _TOKEN.match(token):
            return (
                f"{what} must be '/'-separated tokens of letters, digits and '_', "
                f"none starting with a digit (bad token {token!r})"
            )
    return None


def namespace_problem(namespace: str) -> str | None:
    """Check: a ROS 2 namespace, / or /a/b, at most 245 characters."""
    if len(namespace) > NAMESPACE_MAX:
        return f"a namespace must have at most {NAMESPACE_MAX} characters"
    return _absolute_problem(namespace, "a namespace")


def check_node(namespace: str, name: str) -> None:
    """Raise ``ConfigError`` when the node's namespace or name is invalid."""
    if problem := namespace_problem(namespace):
        msg = f"ROS 2 namespace {namespace!r}: {problem}"
        raise ConfigError(msg)
    if problem := node_name_problem(name):
        msg = f"ROS 2 node name {name!r}: {problem}"
        raise ConfigError(msg)


def fully_qualified(topic: str, namespace: str = "/", node: str = "retrocam") -> str:
    """The fully qualified name of ``topic`` for a node ``node`` in ``namespace``.

    Raises:
        ConfigError: the topic (or the node it is relative to) is not a valid name.
    """
    check_node(namespace, node)
    if topic in ("", "/"):
        msg = f"ROS 2 topic {topic!r}: a topic needs a name"
        raise ConfigError(msg)
    base = "" if namespace == "/" else namespace
    if topic.startswith("/"):
        full = topic
    elif topic == "~" or topic.startswith("~/"):
        full = f"{base}/{node}{topic[1:]}"
    elif topic.startswith("~"):
        msg = f"ROS 2 topic {topic!r}: '~' must be followed by '/' or nothing"
        raise ConfigError(msg)
    else:
        full = f"{base}/{topic}"
    if problem := _absolute_problem(full, "a topic name"):
        msg = f"ROS 2 topic {topic!r}: {problem}"
        raise ConfigError(msg)
    if len(full) > TOPIC_NAME_MAX:
        msg = f"ROS 2 topic {full!r}: must have at most {TOPIC_NAME_MAX} characters"
        raise ConfigError(msg)
    return full


def dds_type_name(msgtype: str) -> str:
    """The DDS name of a ROS 2 type: ``geometry_msgs/msg/PoseArray`` -> ``geometry_msgs::msg::dds_::PoseArray_``."""
    parts = msgtype.split("/")
    if len(parts) != 3 or not all(_TOKEN.match(p) for p in parts):
        msg = f"ROS 2 type {msgtype!r}: expected package/msg/Name"
        raise ConfigError(msg)
    package, kind, name = parts
    return f"{package}::{kind}::dds_::{name}_"


def mangle(name: str) -> str:
    """A name as one chunk of a Zenoh key: every ``/`` becomes ``%`` (``/`` alone is ``%``)."""
    return name.replace("/", "%")


def key_prefix(value: str) -> str | None:
    """Check: chunks of a Zenoh key expression, with none of Zenoh's special characters."""
    chunks = value.strip("/").split("/")
    if not value.strip("/"):
        return "must not be empty"
    bad = set("*$?#") & set(value)
    if bad or any(not c or c.strip() != c or any(ch.isspace() for ch in c) for c in chunks):
        return "must be '/'-separated chunks without spaces or any of * $ ? #"
    return None
