"""The QoS of a ROS 2 publisher, and how rmw_zenoh writes it into a liveliness token.

``Qos`` holds what a ROS 2 user sets on a publisher: reliability, durability
and the KEEP_LAST depth. Deadline, lifespan and liveliness stay at ROS 2's
defaults (infinite, infinite, automatic).

rmw_zenoh writes a QoS as six ``:``-separated fields, each left empty when it
equals rmw_zenoh's own default (reliable, volatile, keep-last 42, infinite
deadline and lifespan, automatic liveliness with infinite lease)::

    <reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<lease s>,<ns>

with the policies as the numbers of the ``rmw_qos_*_policy_e`` enumerations
(reliability 1 reliable, 2 best effort; durability 1 transient local,
2 volatile; history 1 keep last, 2 keep all). A default reliable, volatile,
keep-last-10 publisher therefore reads ``::,10:,:,:,,``, and a transient-local
keep-last-1 publisher (``/tf_static``) ``:1:,1:,:,:,,``.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ConfigError

RELIABILITY_RELIABLE = 1
RELIABILITY_BEST_EFFORT = 2
DURABILITY_TRANSIENT_LOCAL = 1
DURABILITY_VOLATILE = 2

#: rmw_zenoh's depth for KEEP_LAST when a publisher asks for depth 0.
RMW_ZENOH_DEFAULT_DEPTH = 42


@dataclass(frozen=True)
class Qos:
    """What ROS 2 users set on a publisher.

    Attributes:
        reliable: RELIABLE (True) or BEST_EFFORT (False).
        transient_local: TRANSIENT_LOCAL durability: the last ``depth`` samples
            are kept for subscribers that join later (``/tf_static``).
        depth: the KEEP_LAST depth; 0 lets the middleware choose (rmw_zenoh: 42).
    """

    reliable: bool = True
    transient_local: bool = False
    depth: int = 10

    def __post_init__(self) -> None:
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or self.depth < 0:
            msg = f"QoS depth must be a non-negative integer, got {self.depth!r}"
            raise ConfigError(msg)

    @property
    def effective_depth(self) -> int:
        """The depth a publisher really keeps (0 means rmw_zenoh's 42)."""
        return self.depth or RMW_ZENOH_DEFAULT_DEPTH


#: A default publisher's QoS: reliable, volatile, keep last 10 (rclcpp's default).
DEFAULT_QOS = Qos()


def qos_keyexpr(qos: Qos) -> str:
    """The QoS as rmw_zenoh writes it in a liveliness token (see the module docstring)."""
    reliability = "" if qos.reliable else str(RELIABILITY_BEST_EFFORT)
    durability = str(DURABILITY_TRANSIENT_LOCAL) if qos.transient_local else ""
    depth = qos.effective_depth
    depth_text = "" if depth == RMW_ZENOH_DEFAULT_DEPTH else str(depth)
    # history KEEP_LAST is the default: empty; deadline, lifespan, liveliness: defaults.
    return f"{reliability}:{durability}:,{depth_text}:,:,:,,"
