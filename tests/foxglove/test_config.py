"""The foxglove output in a configuration: defaults, checks, and a machine without the SDK."""

from __future__ import annotations

import logging
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from retrocam.config import load_config
from retrocam.errors import ConfigError, RetrocamError
from retrocam.foxglove.options import FoxgloveOptions
from retrocam.outputs.foxglove import FoxgloveOutput
from retrocam.outputs.registry import parse_outputs
from tests.conftest import REPO

from .client import FoxgloveClient
from .conftest import start


def test_the_defaults_are_loopback_port_8765_at_10_hz() -> None:
    (cfg,) = parse_outputs(["foxglove"])
    assert cfg.options == FoxgloveOptions()
    assert (cfg.options.host, cfg.options.port) == ("127.0.0.1", 8765)
    assert cfg.options.image_rate_hz == 10.0 and cfg.options.streams == ("color", "ir")
    assert cfg.queue.policy == "drop_oldest"


@pytest.mark.parametrize(
    ("options", "needle"),
    [
        ({"host": "ws://0.0.0.0"}, "neither an IP address nor a host name"),
        ({"host": "127.0.0.1:8765"}, "neither an IP address"),
        ({"port": 70000}, "port"),
        ({"streams": ["depth"]}, "streams"),
        ({"streams": ["ir", "ir"]}, "twice"),
        ({"image_rate_hz": 0}, "image_rate_hz"),
        ({"jpeg_quality": 101}, "jpeg_quality"),
        ({"image_scale": 2}, "image_scale"),
        ({"no_such": 1}, "no_such"),
    ],
)
def test_bad_options_are_one_readable_line(options: dict[str, object], needle: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_outputs([{"foxglove": options}])
    assert needle in str(err.value) and "\n" not in str(err.value)
    assert str(err.value).startswith("outputs[0].foxglove")


def test_two_servers_on_one_port_are_refused_but_free_ports_are_not() -> None:
    with pytest.raises(ConfigError, match="port 8765"):
        parse_outputs(["foxglove", {"foxglove": {"host": "0.0.0.0"}}])
    assert len(parse_outputs([{"foxglove": {"port": 0}}, {"foxglove": {"port": 0}}])) == 2
    assert len(parse_outputs(["foxglove", {"foxglove": {"port": 8766}}])) == 2


def test_a_port_in_use_is_one_readable_line() -> None:
    first = start()
    try:
        with pytest.raises(RetrocamError, match=f"cannot listen on ws://127.0.0.1:{first.port}"):
            FoxgloveOutput(FoxgloveOptions(port=first.port))
    finally:
        first.close()


def _routable_address() -> str | None:
    """This machine's address on its default route (no packet is sent), if it has one."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))  # TEST-NET-1: only the route is looked up
        except OSError:
            return None
        addr = s.getsockname()[0]
    return None if addr.startswith("127.") or addr == "0.0.0.0" else addr


def test_only_loopback_is_bound_unless_another_address_is_configured(
    caplog: pytest.LogCaptureFixture,
) -> None:
    addr = _routable_address()
    if addr is None:
        pytest.skip("this machine has no address besides loopback")
    caplog.set_level(logging.INFO)
    out = start()
    try:
        with socket.create_connection(("127.0.0.1", out.port), timeout=2):
            pass
        with (
            pytest.raises(ConnectionRefusedError),
            socket.create_connection((addr, out.port), timeout=2),
        ):
            pass
    finally:
        out.close()
    assert any("this machine only" in r.getMessage() for r in caplog.records)
    caplog.clear()
    everywhere = start(host="0.0.0.0")
    try:
        with FoxgloveClient(f"ws://{addr}:{everywhere.port}") as client:
            client.pump(0.2)
            assert client.server_info["name"] == "retrocam"
    finally:
        everywhere.close()
    (warning,) = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert "reachable from the network" in warning.getMessage()


def test_without_the_sdk_the_rest_works_and_foxglove_is_one_line(tmp_path: Path) -> None:
    cfg = tmp_path / "view.yaml"
    cfg.write_text(
        "cameras:\n  front: {backend: synthetic, preset: d435, frames: 2, speed: 0}\n"
        f"outputs:\n  - jsonl: {tmp_path / 'p.jsonl'}\n  - foxglove\n"
    )
    # A machine without foxglove-sdk: the import fails as it would there.
    code = (
        "import sys; sys.modules['foxglove'] = None\n"
        "import retrocam\n"
        "from retrocam.outputs.registry import build_outputs, parse_outputs, preflight\n"
        "(jsonl,) = build_outputs(parse_outputs([{'jsonl': sys.argv[2]}])); jsonl.close()\n"
        "from retrocam.cli.main import main\n"
        "sys.exit(main(['run', '-c', sys.argv[1]]))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, str(cfg), str(tmp_path / "q.jsonl")],
        cwd=REPO,
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if "foxglove" in line]
    assert len(lines) == 1, proc.stderr
    assert "retrocam[foxglove]" in lines[0]


def test_an_example_configuration_with_the_view_is_valid() -> None:
    cfg = load_config(REPO / "examples" / "live-view.yaml")
    kinds = [o.kind for o in cfg.outputs]
    assert "foxglove" in kinds


def test_the_port_is_free_again_at_once_after_close() -> None:
    # A reload stops the running outputs, then builds the new ones on the same port.
    first = start()
    client = FoxgloveClient(first.url)
    client.pump(0.2)
    first.close()
    again = FoxgloveOutput(FoxgloveOptions(port=first.port))
    try:
        assert again.port == first.port
    finally:
        again.close()
        client.close()
