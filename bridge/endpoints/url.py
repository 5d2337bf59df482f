"""Endpoint URLs in MAVROS's (mavconn) grammar. Pure: parsing only, no sockets.

Grammar (defaults as mavconn)::

    udp://[bind_host][:port]@[remote_host][:port]   bind 0.0.0.0:14555, remote port 14550;
                                                    an empty remote host is learnt from the first datagram
    udp-b://[bind_host][:port]@[bcast_host][:port]  as udp, but sends to the broadcast address
                                                    (default 255.255.255.255) until a peer is seen
    tcp://[host][:port]                             client, default localhost:5760
    tcp-l://[bind_host][:port]                      server, default 0.0.0.0:5760, any number of clients
    serial:///dev/ttyX[:baud]                       default 57600 baud
    serial-hwfc:///dev/ttyX[:baud]                  the same with RTS/CTS flow control

Hosts are names, IPv4 addresses or ``[IPv6]``. Port 0 binds an ephemeral port.
Every parse error raises EndpointUrlError naming the URL, what is wrong and the
expected form.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Literal

Kind = Literal["udp", "udp-b", "tcp", "tcp-l", "serial"]

DEFAULT_UDP_BIND_PORT = 14555
DEFAULT_UDP_REMOTE_PORT = 14550
DEFAULT_TCP_PORT = 5760
DEFAULT_BAUD = 57600
DEFAULT_BROADCAST = "255.255.255.255"

GRAMMAR: dict[str, str] = {
    "udp": "udp://[bind_host][:port]@[remote_host][:port]",
    "udp-b": "udp-b://[bind_host][:port]@[broadcast_host][:port]",
    "tcp": "tcp://[host][:port]",
    "tcp-l": "tcp-l://[bind_host][:port]",
    "serial": "serial:///dev/ttyX[:baud]",
    "serial-hwfc": "serial-hwfc:///dev/ttyX[:baud]",
}

_HOST_RE = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9.-]{0,251}[A-Za-z0-9])?$")
_BAUDS_MAX = 20_000_000


class EndpointUrlError(ValueError):
    def __init__(self, url: str, reason: str, expected: str | None = None) -> None:
        hint = f" (expected {expected})" if expected else ""
        super().__init__(f"bad endpoint URL {url!r}: {reason}{hint}")
        self.url = url
        self.reason = reason


@dataclass(frozen=True)
class EndpointSpec:
    kind: Kind
    url: str
    bind_host: str = ""
    bind_port: int = 0
    remote_host: str = ""  # udp: "" = learn from the first datagram
    remote_port: int = 0
    device: str = ""
    baud: int = 0
    hwfc: bool = False

    @property
    def is_network(self) -> bool:
        return self.kind != "serial"

    def with_port_offset(self, offset: int) -> "EndpointSpec":
        """Ports shifted by ``offset`` (``--instance N``, as PX4 SITL); port 0 (ephemeral) stays 0."""
        if offset == 0 or self.kind == "serial":
            return self

        def shift(p: int) -> int:
            if p == 0:
                return 0
            q = p + offset
            if not 1 <= q <= 65535:
                raise EndpointUrlError(self.url, f"port {p} + instance offset {offset} is outside 1..65535")
            return q

        return dataclasses.replace(self, bind_port=shift(self.bind_port), remote_port=shift(self.remote_port))

    def describe(self) -> str:
        if self.kind == "serial":
            return f"serial {self.device} @ {self.baud} baud{' (hwfc)' if self.hwfc else ''}"
        if self.kind in ("udp", "udp-b"):
            remote = f"{self.remote_host or '<learnt>'}:{self.remote_port}"
            return f"{self.kind} bind {self.bind_host}:{self.bind_port} -> {remote}"
        if self.kind == "tcp":
            return f"tcp client -> {self.remote_host}:{self.remote_port}"
        return f"tcp server on {self.bind_host}:{self.bind_port}"


def _parse_port(url: str, text: str, what: str, expected: str) -> int:
    if not text.isdigit():
        raise EndpointUrlError(url, f"{what} port {text!r} is not a number", expected)
    port = int(text)
    if not 0 <= port <= 65535:
        raise EndpointUrlError(url, f"{what} port {port} is outside 0..65535", expected)
    return port


def _split_host_port(url: str, text: str, default_host: str, default_port: int, what: str, expected: str) -> tuple[str, int]:
    """``host``, ``host:port``, ``:port``, ``[v6]:port`` or ``""``."""
    host, port_text = text, ""
    if text.startswith("["):
        end = text.find("]")
        if end < 0:
            raise EndpointUrlError(url, f"{what} address {text!r} has '[' without ']'", expected)
        host, rest = text[1:end], text[end + 1 :]
        if rest and not rest.startswith(":"):
            raise EndpointUrlError(url, f"unexpected {rest!r} after {what} address [{host}]", expected)
        port_text = rest[1:] if rest else ""
        if ":" not in host:
            raise EndpointUrlError(url, f"{what} address [{host}] is not an IPv6 address", expected)
    elif ":" in text:
        host, _, port_text = text.rpartition(":")
        if ":" in host:
            raise EndpointUrlError(url, f"{what} address {text!r}: write IPv6 addresses as [addr]:port", expected)
        if port_text == "":
            raise EndpointUrlError(url, f"{what} address {text!r} has ':' but no port", expected)
    if host and not text.startswith("[") and not _HOST_RE.match(host):
        raise EndpointUrlError(url, f"{what} host {host!r} is not a valid host name or address", expected)
    port = _parse_port(url, port_text, what, expected) if port_text else default_port
    return host or default_host, port


def parse_endpoint_url(url: str) -> EndpointSpec:
    """Parse one endpoint URL; raise EndpointUrlError with a clear reason."""
    if not isinstance(url, str) or not url.strip():
        raise EndpointUrlError(str(url), "empty URL", "one of " + ", ".join(GRAMMAR.values()))
    url = url.strip()
    scheme, sep, rest = url.partition("://")
    if not sep:
        raise EndpointUrlError(url, "missing '://'", "one of " + ", ".join(GRAMMAR.values()))
    scheme = scheme.lower()
    if scheme not in GRAMMAR:
        raise EndpointUrlError(url, f"unknown scheme {scheme!r}; known: {', '.join(GRAMMAR)}")
    expected = GRAMMAR[scheme]
    if "?" in rest or "#" in rest:
        raise EndpointUrlError(url, "query/fragment parameters are not supported", expected)
    if rest.endswith("/") and scheme not in ("serial", "serial-hwfc"):
        rest = rest[:-1]

    if scheme in ("serial", "serial-hwfc"):
        if not rest.startswith("/"):
            raise EndpointUrlError(url, "the device must be an absolute path (three slashes: serial:///dev/ttyACM0)", expected)
        device, baud = rest, DEFAULT_BAUD
        head, colon, tail = rest.rpartition(":")
        if colon:
            if not tail.isdigit():
                raise EndpointUrlError(url, f"baud rate {tail!r} is not a number", expected)
            device, baud = head, int(tail)
            if not 50 <= baud <= _BAUDS_MAX:
                raise EndpointUrlError(url, f"baud rate {baud} is outside 50..{_BAUDS_MAX}", expected)
        if device in ("/", "") or device.endswith("/"):
            raise EndpointUrlError(url, f"device path {device!r} names no device", expected)
        return EndpointSpec(kind="serial", url=url, device=device, baud=baud, hwfc=scheme == "serial-hwfc")

    if scheme in ("udp", "udp-b"):
        if rest.count("@") != 1:
            reason = "missing '@' between the bind and the remote address" if "@" not in rest else "more than one '@'"
            raise EndpointUrlError(url, reason, expected)
        bind_text, remote_text = rest.split("@")
        bind_host, bind_port = _split_host_port(url, bind_text, "0.0.0.0", DEFAULT_UDP_BIND_PORT, "bind", expected)
        default_remote = DEFAULT_BROADCAST if scheme == "udp-b" else ""
        remote_host, remote_port = _split_host_port(url, remote_text, default_remote, DEFAULT_UDP_REMOTE_PORT, "remote", expected)
        if remote_port == 0:
            raise EndpointUrlError(url, "remote port 0 cannot be sent to", expected)
        return EndpointSpec(kind=scheme, url=url, bind_host=bind_host, bind_port=bind_port,  # type: ignore[arg-type]
                            remote_host=remote_host, remote_port=remote_port)

    if "@" in rest:
        raise EndpointUrlError(url, "'@' is only used by udp:// and udp-b://", expected)
    if scheme == "tcp":
        host, port = _split_host_port(url, rest, "localhost", DEFAULT_TCP_PORT, "server", expected)
        if port == 0:
            raise EndpointUrlError(url, "server port 0 cannot be connected to", expected)
        return EndpointSpec(kind="tcp", url=url, remote_host=host, remote_port=port)
    host, port = _split_host_port(url, rest, "0.0.0.0", DEFAULT_TCP_PORT, "bind", expected)
    return EndpointSpec(kind="tcp-l", url=url, bind_host=host, bind_port=port)
