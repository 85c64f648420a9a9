"""``retrocam status``: one screen of a running daemon's health."""

from __future__ import annotations

import argparse
import json
from typing import Any

from ..errors import RetrocamError
from .arguments import seconds
from .zenoh_client import add_session_arguments, client_config, need_zenoh, query


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("status", help="show a running daemon's health (over Zenoh)")
    add_session_arguments(p)
    p.add_argument("--json", action="store_true", help="the raw status JSON")
    p.add_argument(
        "--timeout",
        type=seconds,
        help="seconds to wait for the daemon (default: the config's query_timeout_s, else 2)",
    )
    p.set_defaults(func=run)


def _ms(p: dict[str, Any] | None, key: str) -> str:
    v = (p or {}).get(key)
    return "-" if v is None else f"{v:.1f}"


def _clock(clock: dict[str, Any] | None) -> str:
    """One line on how the camera's stamps reach the host clock (docs/timestamps.md)."""
    if not clock or not clock.get("source"):
        return ""
    parts = [f"clock {clock['source']}"]
    if clock["source"] == "mapped":
        parts.append(f"drift {clock['drift_ppm']:+.1f} ppm")
        if not clock.get("settled"):
            parts.append("settling")
    if clock.get("residual_p99_ms") is not None:
        parts.append(f"arrival jitter p99 {clock['residual_p99_ms']:.1f} ms")
    if clock.get("resets"):
        parts.append(f"{clock['resets']} resets")
    return ", ".join(parts)


#: ``daemon.camera_runner.FINAL``, spelled out: this command does not import the daemon.
FINAL_STATES = ("ended", "stopped", "failed")


def _process(camera: dict[str, Any]) -> str:
    """A camera's process (``pipeline.camera_processes``) once it has died at least once."""
    proc = camera.get("process") or {}
    lost = camera.get("lost") or 0
    if not proc.get("restarts") and not lost:
        return ""
    # A camera that failed or ended has no process any more: its pid is the last one's.
    which = "last process" if camera.get("state") in FINAL_STATES else "process"
    return (
        f"{which} {proc.get('pid')}, {proc.get('restarts', 0)} restarts, "
        f"{lost} pairs lost with dead processes"
    )


def render(status: dict[str, Any]) -> str:
    """The status as a few lines of text."""
    lines = [f"retrocam daemon, up {status['uptime_s']:.0f} s, config {status['config']}"]
    header = (
        f"{'camera':<12} {'state':<13} {'in/s':>6} {'out/s':>6} {'dropped':>8} "
        f"{'unpaired':>9} {'lat p50':>8} {'p99':>6}  emitter"
    )
    lines.append(header)
    for name, c in status["cameras"].items():
        em = c.get("emitter") or {}
        emitter = em.get("mode", "-") if "error" not in em else f"error: {em['error']}"
        lines.append(
            f"{name:<12} {c['state']:<13} {c['fps_in']:>6.1f} {c['fps_out']:>6.1f} {c.get('dropped', 0):>8} "
            f"{c['unpaired']:>9} {_ms(c.get('latency_ms'), 'p50'):>8} {_ms(c.get('latency_ms'), 'p99'):>6}  {emitter}"
        )
        if c.get("error"):
            lines.append(f"{'':<12} {c['error']}")
        clock = _clock(c.get("clock"))
        if clock:
            lines.append(f"{'':<12} {clock}")
        process = _process(c)
        if process:
            lines.append(f"{'':<12} {process}")
    for out, n in (status.get("output_errors") or {}).items():
        lines.append(f"output {out}: {n} failed writes")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    zl = need_zenoh()
    cfg = client_config(args)
    session = zl.open_session(cfg)
    try:
        timeout = cfg.query_timeout_s if args.timeout is None else args.timeout
        status = query(session, f"{cfg.prefix}/status", timeout)
    finally:
        session.close()
    if status is None:
        raise RetrocamError(
            f"no daemon answered on {cfg.prefix}/status via {', '.join(cfg.connect)}"
        )
    print(json.dumps(status, indent=2) if args.json else render(status))
    return 0
