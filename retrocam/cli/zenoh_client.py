"""What ``listen``, ``emitter`` and ``status`` share: a Zenoh session towards a running daemon."""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from typing import Any

from ..config import load_config
from ..errors import ConfigError, RetrocamError
from ..transport.zenoh_config import ZenohOptions


def add_session_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "-c", "--config", help="the daemon's configuration (for its zenoh section and cameras)"
    )
    p.add_argument(
        "--connect",
        action="append",
        help="Zenoh endpoint of the daemon (default: the config's listen endpoints on this "
        "machine, else tcp/127.0.0.1:7448, the daemon's default)",
    )
    p.add_argument("--prefix", help="key prefix (default: the config's, else retrocam)")


def local_endpoint(endpoint: str) -> str | None:
    """Where a client on this machine reaches a daemon that listens on ``endpoint``.

    A wildcard address (``0.0.0.0``, ``[::]``) is reached on loopback. A port
    chosen by the system (``:0``) cannot be known in advance: None.
    """
    if endpoint.rsplit(":", 1)[-1].split("#", maxsplit=1)[0] == "0":
        return None
    return endpoint.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]")


def client_config(args: argparse.Namespace) -> ZenohOptions:
    """A peer that listens on nothing and connects to the daemon.

    Where to: ``--connect`` when given; else the daemon's own listen endpoints
    (the configuration's, else the default ``tcp/127.0.0.1:7448``), which work
    with or without a router; else, when the daemon listens on none that can be
    known, the endpoints the daemon connects to (a router), through which it is
    found by gossip.
    """
    base = (load_config(args.config).zenoh() if args.config else None) or ZenohOptions()
    direct = [e for e in map(local_endpoint, base.listen) if e]
    if args.connect:
        connect = tuple(args.connect)
    elif direct:
        connect = tuple(direct)
    else:
        connect = base.connect
    # Straight to the daemon, a client needs no other sessions' endpoints.
    gossip = not (args.connect or direct) and base.gossip_scouting
    return replace(
        base,
        mode="peer",
        listen=(),
        connect=connect,
        gossip_scouting=gossip,
        prefix=args.prefix or base.prefix,
    )


class _NoAnswerError(Exception):
    """Zenoh's own error reply (no daemon's JSON): nobody answered in time."""


def _ask(session: Any, selector: str, timeout_s: float, payload: bytes | None) -> Any | None:
    kwargs: dict[str, Any] = {"timeout": timeout_s}
    if payload:
        kwargs["payload"] = payload
    for reply in session.get(selector, **kwargs):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
        err = reply.err.payload.to_bytes() if reply.err is not None else b""
        try:
            message = json.loads(err)["error"]
        except (ValueError, KeyError, TypeError):
            raise _NoAnswerError(err.decode(errors="replace")) from None
        raise RetrocamError(str(message))
    return None


def query(
    session: Any,
    selector: str,
    timeout_s: float,
    payload: bytes | None = None,
    idempotent: bool = True,
) -> Any | None:
    """The first reply's JSON, or None when no daemon answered within ``timeout_s``.

    A fresh session takes a moment to connect to its peer and to learn its
    queryables, and a query sent before that reaches nobody. An idempotent
    request (a get) is therefore repeated in short slices until one is
    answered or the time is up. A request that changes something is sent
    once, with all the time there is: find the daemon with a get first.

    Raises:
        RetrocamError: the daemon answered with an error, or (a request sent
            once) did not answer in time.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        try:
            if not idempotent:
                return _ask(session, selector, max(0.05, left), payload)
            answer = _ask(session, selector, max(0.05, min(0.5, left)), payload)
        except _NoAnswerError as exc:
            if not idempotent:
                msg = f"{selector}: no answer within {timeout_s:g} s ({exc})"
                raise RetrocamError(msg) from None
            answer = None
        if answer is not None:
            return answer
        if time.monotonic() >= deadline:
            return None
        time.sleep(0.05)


def need_zenoh() -> Any:
    try:
        from ..transport import zenoh_session
    except ImportError:
        raise ConfigError("this command needs Zenoh: pip install 'retrocam[zenoh]'") from None
    return zenoh_session
