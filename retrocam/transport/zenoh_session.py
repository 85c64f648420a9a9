"""Opening a Zenoh session from ``ZenohOptions``, with Zenoh's errors as one readable line.

The session is configured as rmw_zenoh configures its own (see
``zenoh_config.py`` for the defaults and why): gossip scouting on, multicast
scouting as configured (off by default), and timestamping on, which Zenoh's
advanced publishers need for their caches (transient-local topics such as
``/tf_static``).

Connecting is allowed to fail in peer and router mode: the session opens and
keeps retrying in the background (every 1 s, growing to 4 s), so the daemon
starts without a router and joins one that starts later. A client-mode session
has nobody else to talk to, so there a failed connect stays an error.
"""

from __future__ import annotations

import json
import re

import zenoh

from ..errors import RetrocamError
from .zenoh_config import ZenohOptions

#: How a session retries endpoints it could not connect to (milliseconds, factor).
RETRY = {"period_init_ms": 1000, "period_max_ms": 4000, "period_increase_factor": 2}


def session_config(cfg: ZenohOptions) -> zenoh.Config:
    """A Zenoh configuration from the options."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    if cfg.mode != "client":
        conf.insert_json5("connect/exit_on_failure", "false")
        conf.insert_json5("connect/timeout_ms", "-1")  # keep retrying, never give up
        conf.insert_json5("connect/retry", json.dumps(RETRY))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    conf.insert_json5("scouting/gossip/enabled", json.dumps(cfg.gossip_scouting))
    conf.insert_json5("timestamping/enabled", "true")
    return conf


def _hint(text: str, cfg: ZenohOptions) -> str:
    """A short explanation of Zenoh's error for the common causes, or ''."""
    if "Address already in use" in text:
        taken = re.search(r"bound to (\S+?):? ", text)
        where = taken.group(1) if taken else "a listen endpoint"
        return (
            f"{where} is already in use by another process. Port 7447 belongs to a Zenoh "
            "router (rmw_zenohd, zenoh-bridge-ros2dds); another retrocam daemon may hold "
            "7448. Choose a free port in the zenoh output's 'listen'"
        )
    if "invalid socket address" in text or "Invalid" in text:
        return "an endpoint is malformed; write it as tcp/HOST:PORT, e.g. tcp/127.0.0.1:7448"
    if "Unable to connect" in text and cfg.mode == "client":
        return "nothing answers there; a client needs a running router or peer"
    return ""


def open_session(cfg: ZenohOptions) -> zenoh.Session:
    """Open a session, turning Zenoh's errors into one readable line."""
    try:
        return zenoh.open(session_config(cfg))
    except Exception as exc:  # zenoh raises ZError for bad endpoints, ports in use, ...
        text = " ".join(str(exc).split())
        hint = _hint(text, cfg)
        detail = hint or re.sub(r" at /\S+", "", text)
        msg = (
            f"zenoh: cannot open a session (listen {list(cfg.listen)}, "
            f"connect {list(cfg.connect)}): {detail}"
        )
        raise RetrocamError(msg) from None
