"""The ROS 2 domain id: from the configuration, else ``ROS_DOMAIN_ID``, else 0.

ROS 2 keeps nodes of different domains apart; rmw_zenoh does so by the first
chunk of every key. A configured ``domain_id`` wins, because a daemon started
by systemd has no login shell's environment and the configuration file is the
one place a user looks. Without one, ``ROS_DOMAIN_ID`` is honoured as every
ROS 2 node honours it (set it in the unit with ``Environment=``), and without
that the domain is 0, ROS 2's default.

Valid ids are 0 to 232: the range ROS 2 documents, from DDS's port
arithmetic. rmw_zenoh itself takes any id (it only writes it into keys,
``rmw_init.cpp``), but a robot whose nodes use DDS too, or reach retrocam
through zenoh-bridge-ros2dds, cannot go beyond 232, so retrocam keeps to the
range every middleware shares.
"""

from __future__ import annotations

import os

from ..errors import ConfigError

DOMAIN_ID_MAX = 232


def domain_problem(value: int | None) -> str | None:
    """Check: 0 to 232."""
    if value is None or 0 <= value <= DOMAIN_ID_MAX:
        return None
    return f"must be between 0 and {DOMAIN_ID_MAX} (a ROS 2 domain id)"


def resolve_domain_id(value: int | None, environ: dict[str, str] | None = None) -> int:
    """The domain: ``value``, else ``$ROS_DOMAIN_ID``, else 0.

    Raises:
        ConfigError: the value or the environment variable is not a domain id.
    """
    env = os.environ if environ is None else environ
    if value is None:
        text = env.get("ROS_DOMAIN_ID", "").strip()
        if not text:
            return 0
        try:
            value = int(text)
        except ValueError:
            msg = f"ROS_DOMAIN_ID={text!r}: expected an integer between 0 and {DOMAIN_ID_MAX}"
            raise ConfigError(msg) from None
        if problem := domain_problem(value):
            msg = f"ROS_DOMAIN_ID={text!r}: {problem}"
            raise ConfigError(msg)
        return value
    if isinstance(value, bool) or not isinstance(value, int) or (problem := domain_problem(value)):
        msg = f"ROS 2 domain id {value!r}: must be an integer between 0 and {DOMAIN_ID_MAX}"
        raise ConfigError(msg)
    return value
