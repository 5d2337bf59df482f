"""Non-blocking transports behind endpoint URLs, for one select() loop.

Each Endpoint has a name (``fcu``, ``gcs0``, ``api1``) and one or more links
(a tcp-l server has one link per client: ``gcs0#3``). The owner selects on
``read_fds()`` / ``write_fds()`` and calls ``on_readable(fd)``, which returns
``(link, data, is_datagram)`` chunks, and ``tick(now)`` for reconnects.
Nothing here raises on network faults: they are counted and retried.
"""

from __future__ import annotations

import errno
import logging
import socket
from collections.abc import Callable

from bridge.endpoints.url import EndpointSpec

log = logging.getLogger(__name__)

Chunk = tuple[str, bytes, bool, object]  # (link, data, is_datagram, sender address or None)
RECONNECT_S = 1.0
_MAX_DATAGRAMS_PER_WAKE = 256
_NOT_PEER_LOG_MAX = 32  # senders logged by address; more are still counted (spoofed addresses must not flood the log)


class Endpoint:
    def __init__(self, name: str, spec: EndpointSpec) -> None:
        self.name = name
        self.spec = spec
        # rx_not_peer: frames dropped by the peer rule (docs/bridge.md "Who is the peer")
        self.counters: dict[str, int] = {"rx_bytes": 0, "tx_bytes": 0, "tx_errors": 0, "tx_no_peer": 0,
                                         "rx_not_peer": 0}
        self.on_peer: Callable[[str, str], None] | None = None  # (link, description)
        # udp:// with a remote host in the URL: only that address is heard (the peer never changes)
        self.named_remote = False
        # anyone who can reach the endpoint can talk on it (a learnt or broadcast UDP remote, a TCP
        # server): with signing on, the bridge verifies its frames (bridge/node.py _admit)
        self.open_to_anyone = False

    def read_fds(self) -> list[int]:
        return []

    def write_fds(self) -> list[int]:
        return []

    def on_readable(self, fd: int, now: float) -> list[Chunk]:
        return []

    def on_writable(self, fd: int, now: float) -> None:
        pass

    def links(self) -> list[str]:
        return [self.name]

    def send(self, link: str, data: bytes) -> bool:
        raise NotImplementedError

    def tick(self, now: float) -> list[str]:
        """Reconnect what is down; returns links that went away (for the router)."""
        return []

    def next_deadline(self) -> float:
        return float("inf")

    def accept_peer(self, addr: object) -> None:
        """``addr`` sent a frame that may make it the peer (bridge/node.py ``_admit`` decides)."""

    def is_peer(self, addr: object) -> bool:
        """Is ``addr`` the peer? Links without sender addresses (tcp, serial) have nobody else on them."""
        return True

    def drop_not_peer(self, addr: object, why: str) -> None:
        """A frame from ``addr`` dropped by the peer rule: counted always, logged once per sender."""
        self.counters["rx_not_peer"] += 1

    @property
    def local_address(self) -> tuple[str, int] | None:
        return None

    def close(self) -> None:
        pass

    def _peer(self, link: str, text: str) -> None:
        log.info("%s: %s", link, text)
        if self.on_peer:
            self.on_peer(link, text)


class UdpEndpoint(Endpoint):
    """udp:// (named or learnt remote) and udp-b:// (broadcast until a peer is seen).

    A remote named in the URL is kept: nothing else is ever sent to, and frames from other
    senders are dropped (``drop_not_peer``). A learnt remote (``udp://:14030@``, udp-b) is the
    last sender the owner accepted as the peer (``accept_peer``): as mavconn without signing,
    only a sender of correctly signed frames with signing on (docs/bridge.md "Who is the peer").
    """

    def __init__(self, name: str, spec: EndpointSpec) -> None:
        super().__init__(name, spec)
        family = socket.AF_INET6 if ":" in spec.bind_host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if spec.kind == "udp-b":
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((spec.bind_host, spec.bind_port))
        self.sock.setblocking(False)
        self.remote: tuple | None = None
        if spec.remote_host:
            try:
                info = socket.getaddrinfo(spec.remote_host, spec.remote_port, family, socket.SOCK_DGRAM)
                self.remote = info[0][4]
            except socket.gaierror as exc:
                raise OSError(f"{spec.url}: cannot resolve remote host {spec.remote_host!r}: {exc}") from None
        self.named_remote = spec.kind == "udp" and bool(spec.remote_host)
        self.open_to_anyone = not self.named_remote
        self.peer_seen = False
        self._not_peer_logged: set[tuple] = set()

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()[:2]

    def read_fds(self) -> list[int]:
        return [self.sock.fileno()]

    def on_readable(self, fd: int, now: float) -> list[Chunk]:
        out: list[Chunk] = []
        for _ in range(_MAX_DATAGRAMS_PER_WAKE):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ECONNREFUSED reported from an earlier send
                self.counters["rx_errors"] = self.counters.get("rx_errors", 0) + 1
                if exc.errno in (errno.ECONNREFUSED, errno.EHOSTUNREACH, errno.ENETUNREACH):
                    continue
                break
            self.counters["rx_bytes"] += len(data)
            out.append((self.name, data, True, addr))
        return out

    def is_peer(self, addr: tuple) -> bool:
        # (host, port) only: an AF_INET6 address also carries flow info and scope id
        return self.remote is not None and tuple(addr[:2]) == tuple(self.remote[:2])

    def accept_peer(self, addr: tuple) -> None:
        """The owner accepted a frame from ``addr`` as the peer's: a learnt remote follows it (as
        mavconn: the last such sender); a named remote never changes."""
        if self.named_remote:
            return
        if not self.is_peer(addr):
            old = self.remote
            self.remote = addr
            self._peer(self.name, f"peer {addr[0]}:{addr[1]}" + (f" (was {old[0]}:{old[1]})" if old else ""))
        self.peer_seen = True

    def drop_not_peer(self, addr: tuple, why: str) -> None:
        self.counters["rx_not_peer"] += 1
        key = tuple(addr[:2])
        if key in self._not_peer_logged:
            return
        if len(self._not_peer_logged) < _NOT_PEER_LOG_MAX:
            self._not_peer_logged.add(key)
            peer = f"{self.remote[0]}:{self.remote[1]}" if self.remote else "none yet"
            log.warning("%s: frames from %s:%d dropped: %s (peer %s; counted in %s_rx_not_peer, "
                        "logged once per sender)", self.name, key[0], key[1], why, peer, self.name)
        elif len(self._not_peer_logged) == _NOT_PEER_LOG_MAX:
            self._not_peer_logged.add(("more", 0))  # one line, then counted only
            log.warning("%s: more than %d senders that are not the peer: no longer logged, still counted in "
                        "%s_rx_not_peer", self.name, _NOT_PEER_LOG_MAX, self.name)

    def send(self, link: str, data: bytes) -> bool:
        if self.remote is None:
            self.counters["tx_no_peer"] += 1
            return False
        try:
            self.sock.sendto(data, self.remote)
        except (BlockingIOError, InterruptedError):
            self.counters["tx_errors"] += 1
            return False
        except OSError:
            self.counters["tx_errors"] += 1
            return False
        self.counters["tx_bytes"] += len(data)
        return True

    def close(self) -> None:
        self.sock.close()


class _Stream:
    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.out = bytearray()


class TcpClientEndpoint(Endpoint):
    def __init__(self, name: str, spec: EndpointSpec) -> None:
        super().__init__(name, spec)
        self.conn: _Stream | None = None
        self.connecting = False
        self.retry_at = 0.0
        self.connects = 0

    def _start_connect(self, now: float) -> None:
        try:
            info = socket.getaddrinfo(self.spec.remote_host, self.spec.remote_port, 0, socket.SOCK_STREAM)[0]
        except socket.gaierror:
            self.retry_at = now + RECONNECT_S
            return
        sock = socket.socket(info[0], socket.SOCK_STREAM)
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        rc = sock.connect_ex(info[4])
        if rc not in (0, errno.EINPROGRESS, errno.EWOULDBLOCK):
            sock.close()
            self.retry_at = now + RECONNECT_S
            return
        self.conn = _Stream(sock)
        self.connecting = rc != 0
        if not self.connecting:
            self._connected()

    def _connected(self) -> None:
        self.connects += 1
        self._peer(self.name, f"connected to {self.spec.remote_host}:{self.spec.remote_port}")

    def _drop(self, now: float) -> None:
        if self.conn:
            self.conn.sock.close()
        self.conn = None
        self.connecting = False
        self.retry_at = now + RECONNECT_S

    def read_fds(self) -> list[int]:
        return [self.conn.sock.fileno()] if self.conn and not self.connecting else []

    def write_fds(self) -> list[int]:
        if self.conn and (self.connecting or self.conn.out):
            return [self.conn.sock.fileno()]
        return []

    def on_writable(self, fd: int, now: float) -> None:
        if not self.conn:
            return
        if self.connecting:
            err = self.conn.sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err:
                self._drop(now)
                return
            self.connecting = False
            self._connected()
        self._flush(now)

    def _flush(self, now: float) -> None:
        conn = self.conn
        if not conn or not conn.out:
            return
        try:
            n = conn.sock.send(conn.out)
            del conn.out[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._drop(now)

    def on_readable(self, fd: int, now: float) -> list[Chunk]:
        if not self.conn:
            return []
        try:
            data = self.conn.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            data = b""
        if not data:
            self._drop(now)
            return []
        self.counters["rx_bytes"] += len(data)
        return [(self.name, data, False, None)]

    def send(self, link: str, data: bytes) -> bool:
        if not self.conn or self.connecting:
            self.counters["tx_no_peer"] += 1
            return False
        if len(self.conn.out) > (1 << 20):  # a stalled peer must not grow memory
            self.counters["tx_errors"] += 1
            return False
        self.conn.out += data
        self._flush(0.0)
        self.counters["tx_bytes"] += len(data)
        return True

    def tick(self, now: float) -> list[str]:
        if self.conn is None and now >= self.retry_at:
            self._start_connect(now)
        return []

    def next_deadline(self) -> float:
        return self.retry_at if self.conn is None else float("inf")

    def close(self) -> None:
        if self.conn:
            self.conn.sock.close()
            self.conn = None


class TcpServerEndpoint(Endpoint):
    def __init__(self, name: str, spec: EndpointSpec) -> None:
        super().__init__(name, spec)
        family = socket.AF_INET6 if ":" in spec.bind_host else socket.AF_INET
        self.listener = socket.socket(family, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind((spec.bind_host, spec.bind_port))
        self.listener.listen(8)
        self.listener.setblocking(False)
        self.open_to_anyone = True  # any client may connect
        self.clients: dict[str, _Stream] = {}
        self._by_fd: dict[int, str] = {}
        self._n = 0
        self._gone: list[str] = []

    @property
    def local_address(self) -> tuple[str, int]:
        return self.listener.getsockname()[:2]

    def links(self) -> list[str]:
        return list(self.clients)

    def read_fds(self) -> list[int]:
        return [self.listener.fileno(), *self._by_fd]

    def write_fds(self) -> list[int]:
        return [c.sock.fileno() for c in self.clients.values() if c.out]

    def on_readable(self, fd: int, now: float) -> list[Chunk]:
        if fd == self.listener.fileno():
            try:
                sock, addr = self.listener.accept()
            except OSError:
                return []
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._n += 1
            link = f"{self.name}#{self._n}"
            self.clients[link] = _Stream(sock)
            self._by_fd[sock.fileno()] = link
            self._peer(link, f"client {addr[0]}:{addr[1]}")
            return []
        link = self._by_fd.get(fd)
        if link is None:
            return []
        try:
            data = self.clients[link].sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            data = b""
        if not data:
            self._close_client(link)
            return []
        self.counters["rx_bytes"] += len(data)
        return [(link, data, False, None)]

    def on_writable(self, fd: int, now: float) -> None:
        link = self._by_fd.get(fd)
        if link:
            self._flush(link)

    def _flush(self, link: str) -> None:
        c = self.clients.get(link)
        if not c or not c.out:
            return
        try:
            n = c.sock.send(c.out)
            del c.out[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._close_client(link)

    def _close_client(self, link: str) -> None:
        c = self.clients.pop(link, None)
        if c:
            self._by_fd.pop(c.sock.fileno(), None)
            c.sock.close()
            self._gone.append(link)
            self._peer(link, "client gone")

    def send(self, link: str, data: bytes) -> bool:
        c = self.clients.get(link)
        if c is None:
            self.counters["tx_no_peer"] += 1
            return False
        if len(c.out) > (1 << 20):
            self.counters["tx_errors"] += 1
            return False
        c.out += data
        self._flush(link)
        self.counters["tx_bytes"] += len(data)
        return True

    def tick(self, now: float) -> list[str]:
        gone, self._gone = self._gone, []
        return gone

    def close(self) -> None:
        for link in list(self.clients):
            self._close_client(link)
        self.listener.close()


class SerialEndpoint(Endpoint):
    """serial:// through pyserial (the library pymavlink's mavserial uses), non-blocking.

    pymavlink's mavutil.mavserial is not used because mavutil binds the global
    dialect; the bridge parses with its explicit dialect object instead.
    A port that fails (unplugged USB) is reopened every second.
    """

    def __init__(self, name: str, spec: EndpointSpec) -> None:
        super().__init__(name, spec)
        self.port = None
        self.retry_at = 0.0
        self.out = bytearray()

    def _open(self, now: float) -> None:
        import serial  # pyserial

        try:
            self.port = serial.Serial(self.spec.device, self.spec.baud, timeout=0, write_timeout=0,
                                      rtscts=self.spec.hwfc)
            self._peer(self.name, f"opened {self.spec.device}")
        except (OSError, ValueError, serial.SerialException) as exc:
            if self.counters.get("open_failures", 0) == 0:
                log.warning("%s: cannot open %s: %s (retrying every %.0f s)", self.name, self.spec.device, exc, RECONNECT_S)
            self.counters["open_failures"] = self.counters.get("open_failures", 0) + 1
            self.port = None
            self.retry_at = now + RECONNECT_S

    def _fail(self, now: float) -> None:
        try:
            if self.port:
                self.port.close()
        except Exception:
            pass
        self.port = None
        self.retry_at = now + RECONNECT_S

    def read_fds(self) -> list[int]:
        return [self.port.fileno()] if self.port else []

    def write_fds(self) -> list[int]:
        return [self.port.fileno()] if self.port and self.out else []

    def on_readable(self, fd: int, now: float) -> list[Chunk]:
        try:
            data = self.port.read(65536) if self.port else b""
        except Exception:
            self._fail(now)
            return []
        if not data:
            return []
        self.counters["rx_bytes"] += len(data)
        return [(self.name, bytes(data), False, None)]

    def on_writable(self, fd: int, now: float) -> None:
        self._flush(now)

    def _flush(self, now: float) -> None:
        if not self.port or not self.out:
            return
        import os

        try:
            n = os.write(self.port.fileno(), self.out)
            del self.out[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._fail(now)

    def send(self, link: str, data: bytes) -> bool:
        if not self.port:
            self.counters["tx_no_peer"] += 1
            return False
        if len(self.out) > (1 << 18):
            self.counters["tx_errors"] += 1
            return False
        self.out += data
        self._flush(0.0)
        self.counters["tx_bytes"] += len(data)
        return True

    def tick(self, now: float) -> list[str]:
        if self.port is None and now >= self.retry_at:
            self._open(now)
        return []

    def next_deadline(self) -> float:
        return self.retry_at if self.port is None else float("inf")

    def close(self) -> None:
        if self.port:
            try:
                self.port.close()
            except Exception:
                pass
            self.port = None


def open_endpoint(name: str, spec: EndpointSpec) -> Endpoint:
    if spec.kind in ("udp", "udp-b"):
        return UdpEndpoint(name, spec)
    if spec.kind == "tcp":
        return TcpClientEndpoint(name, spec)
    if spec.kind == "tcp-l":
        return TcpServerEndpoint(name, spec)
    return SerialEndpoint(name, spec)
