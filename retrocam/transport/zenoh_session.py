"""Opening a Zenoh session from ``ZenohOptions``, with Zenoh's errors as one readable line."""

from __future__ import annotations

import json

import zenoh

from ..errors import RetrocamError
from .zenoh_config import ZenohOptions


def session_config(cfg: ZenohOptions) -> zenoh.Config:
    """A Zenoh configuration from the options."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    return conf


def open_session(cfg: ZenohOptions) -> zenoh.Session:
    """Open a session, turning Zenoh's errors into one readable line."""
    try:
        return zenoh.open(session_config(cfg))
    except Exception as exc:  # zenoh raises ZError for bad endpoints, ports in use, ...
        msg = (
            f"zenoh: cannot open a session (listen {list(cfg.listen)}, "
            f"connect {list(cfg.connect)}): {exc}"
        )
        raise RetrocamError(msg) from None
