"""The simulated Pepper's front door: a loopback relay to its qi session, with NAOqi 2.9's TLS and login.

libqi-python cannot listen with a certificate or check a login (its ``Session`` takes no server
configuration), so the simulated Pepper listens on a private loopback port and this relay is what
clients dial. It forwards the qi protocol byte for byte; with ``tls`` it terminates TLS first (a
self-signed certificate, as a 2.9 robot has), with ``credentials`` it reads the client's first qi
message -- the authentication call, whose capability map carries ``auth_user`` and ``auth_token``
-- and refuses a wrong or missing pair the way libqi's server does: an error reply to that call,
then the connection closed. :meth:`QiGateway.drop_links` cuts every client link while the robot
keeps running (a Wi-Fi drop), which a restart of the simulator cannot show.

Services registered on the robot's own session are advertised with the relative endpoint
``qi:ServiceDirectory``, so a client reuses the link it has (through this relay) for all of them.
"""
from __future__ import annotations

import hmac
import logging
import select
import socket
import ssl
import struct
import subprocess
import tempfile
import threading
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

HEADER = struct.Struct("<IIIHBBIII")  # magic, id, size, version, type, flags, service, object, action
MAGIC = 0x42ADDE42
TYPE_ERROR = 3
SERVER_SERVICE, AUTHENTICATE = 0, 8
MAX_AUTH_BYTES = 64 * 1024  # a capability map is a few hundred bytes
HANDSHAKE_TIMEOUT_S = 5.0
CHUNK = 256 * 1024


class GatewayError(RuntimeError):
    """The relay cannot start (no certificate tool, port taken)."""


def self_signed_context(common_name: str = "pepper-sim") -> tuple[ssl.SSLContext, bytes]:
    """A server TLS context with a fresh self-signed EC certificate (made with the openssl CLI),
    and the certificate in DER (for fingerprints)."""
    with tempfile.TemporaryDirectory(prefix="pepper-tls-") as folder:
        key, cert = Path(folder) / "key.pem", Path(folder) / "cert.pem"
        try:
            subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
                            "-nodes", "-keyout", str(key), "-out", str(cert), "-days", "2",
                            "-subj", f"/CN={common_name}"], check=True, capture_output=True, timeout=30)
        except (OSError, subprocess.SubprocessError) as exc:
            raise GatewayError(f"simulated Pepper: cannot make a TLS certificate with openssl: {exc}") from exc
        context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        context.load_cert_chain(cert, key)
        der = ssl.PEM_cert_to_DER_cert(cert.read_text())
    return context, der


class _Reader:
    """Reads the qi serialisation of a capability map (``{sm}``): enough to find the login."""

    def __init__(self, data: bytes) -> None:
        self.data, self.at = data, 0

    def take(self, n: int) -> bytes:
        if self.at + n > len(self.data):
            raise ValueError("truncated")
        chunk = self.data[self.at:self.at + n]
        self.at += n
        return chunk

    def u32(self) -> int:
        return struct.unpack("<I", self.take(4))[0]

    def string(self) -> str:
        return self.take(self.u32()).decode("utf-8", "replace")

    def value(self, signature: str) -> Any:
        if signature == "b":
            return self.take(1) != b"\x00"
        if signature in ("i", "I"):
            return struct.unpack("<" + signature, self.take(4))[0]
        if signature == "s":
            return self.string()
        if signature == "m":
            return self.value(self.string())
        raise ValueError(f"unexpected type {signature!r} in the capability map")

    def capabilities(self) -> dict[str, Any]:
        return {self.string(): self.value("m") for _ in range(self.u32())}


def login_of(payload: bytes) -> tuple[str | None, str | None]:
    """(auth_user, auth_token) of an authentication call's capability map; ValueError if unreadable."""
    caps = _Reader(payload).capabilities()
    user, token = caps.get("auth_user"), caps.get("auth_token")
    return (user if isinstance(user, str) else None), (token if isinstance(token, str) else None)


def error_reply(header: tuple[int, ...], text: str) -> bytes:
    """An error answer to the call ``header`` (the value is a dynamic string, as libqi sends it)."""
    body = text.encode("utf-8")
    payload = struct.pack("<I", 1) + b"s" + struct.pack("<I", len(body)) + body
    _, msg_id, _, _, _, _, service, obj, action = header
    return HEADER.pack(MAGIC, msg_id, len(payload), 0, TYPE_ERROR, 0, service, obj, action) + payload


def _read_exactly(sock: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise ConnectionError("closed")
        data += chunk
    return data


class QiGateway:
    """Relays loopback clients on ``port`` to the qi listener at ``backend`` (host, port)."""

    def __init__(self, backend: tuple[str, int], *, port: int = 0, tls: ssl.SSLContext | None = None,
                 credentials: tuple[str, str] | None = None) -> None:
        self.backend = backend
        self.tls, self.credentials = tls, credentials
        self.refused_logins = 0
        self.connections = 0
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind(("127.0.0.1", port))
        except OSError as exc:
            self._listener.close()
            raise GatewayError(f"simulated Pepper: cannot listen on 127.0.0.1:{port}: {exc.strerror or exc}") from exc
        self._listener.listen(16)
        self._lock = threading.Lock()
        self._links: set[socket.socket] = set()
        self._threads: set[threading.Thread] = set()
        self._closed = threading.Event()
        self._accepter = threading.Thread(target=self._accept, name="pepper-gateway", daemon=True)

    @property
    def port(self) -> int:
        return int(self._listener.getsockname()[1])

    def start(self) -> QiGateway:
        self._accepter.start()
        return self

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            thread = threading.Thread(target=self._serve, args=(client,), name="pepper-link", daemon=True)
            with self._lock:
                if self._closed.is_set():
                    client.close()
                    return
                self.connections += 1
                self._links.add(client)
                self._threads.add(thread)
            thread.start()

    def _serve(self, raw: socket.socket) -> None:
        client: socket.socket = raw
        backend: socket.socket | None = None
        try:
            if self.tls is not None:
                raw.settimeout(HANDSHAKE_TIMEOUT_S)
                client = self.tls.wrap_socket(raw, server_side=True)
                self._track(raw, client)
            first = b""
            if self.credentials is not None:
                client.settimeout(HANDSHAKE_TIMEOUT_S)
                first = self._login(client)
                if not first:
                    return
            client.settimeout(None)
            backend = socket.create_connection(self.backend, timeout=HANDSHAKE_TIMEOUT_S)
            backend.settimeout(None)
            self._track(None, backend)
            if first:
                backend.sendall(first)
            self._pump(client, backend)
        except (OSError, ssl.SSLError, ValueError, ConnectionError) as exc:
            logger.debug("simulated Pepper link ended: %s", exc)
        finally:
            for sock in (client, raw, backend):
                if sock is not None:
                    try:
                        sock.close()
                    except OSError:
                        pass
            with self._lock:
                self._links.difference_update({raw, client, backend})
                self._threads.discard(threading.current_thread())

    def _track(self, old: socket.socket | None, new: socket.socket) -> None:
        with self._lock:
            self._links.discard(old)
            self._links.add(new)

    def _login(self, client: socket.socket) -> bytes:
        """The client's authentication call if its login is right, else b"" after refusing it."""
        head = _read_exactly(client, HEADER.size)
        header = HEADER.unpack(head)
        size = header[2]
        if header[0] != MAGIC or size > MAX_AUTH_BYTES:
            raise ValueError("not a qi client")
        body = _read_exactly(client, size)
        reason = "Authentication failed: no user or token"
        if header[6] == SERVER_SERVICE and header[8] == AUTHENTICATE:
            try:
                user, token = login_of(body)
            except ValueError as exc:
                user = token = None
                reason = f"Authentication failed: {exc}"
            if user is not None and token is not None:
                want_user, want_token = self.credentials
                good = hmac.compare_digest(user.encode(), want_user.encode())
                good &= hmac.compare_digest(token.encode(), want_token.encode())
                if good:
                    return head + body
                reason = "Authentication failed: wrong user or token"
        with self._lock:
            self.refused_logins += 1
        logger.info("simulated Pepper: login refused (%s)", reason)
        client.sendall(error_reply(header, reason))
        return b""

    def _pump(self, client: socket.socket, backend: socket.socket) -> None:
        """Both directions in one thread (an SSL socket must not be read and written from two)."""
        pending = getattr(client, "pending", lambda: 0)
        while not self._closed.is_set():
            ready = [client] if pending() else select.select([client, backend], [], [], 0.5)[0]
            for sock in ready:
                data = sock.recv(CHUNK)
                if not data:
                    return
                (backend if sock is client else client).sendall(data)

    def drop_links(self) -> int:
        """Cut every client link now (the robot keeps running); returns how many were cut."""
        with self._lock:
            links = list(self._links)
        for sock in links:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        return len(links)

    def stop(self, timeout: float = 5.0) -> None:
        self._closed.set()
        for step in (lambda: self._listener.shutdown(socket.SHUT_RDWR), self._listener.close):
            try:  # shutdown wakes the thread blocked in accept()
                step()
            except OSError:
                pass
        self.drop_links()
        self._accepter.join(timeout)
        with self._lock:
            threads = list(self._threads)
        for thread in threads:
            thread.join(timeout)
