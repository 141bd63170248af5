"""The tablet server: the session's routes under its token (403 without it), strict limits, an MJPEG
stream that never queues, the end of the session's page, a clean stop. The page itself in a real
headless Chromium: ``test_tablet_page.py``."""
from __future__ import annotations

import json
import logging
import socket
import threading
import time
from collections.abc import Iterator
from urllib.parse import urlsplit

import cv2
import numpy as np
import pytest

from adapters.tablet import (
    BOUNDARY,
    MAX_HEADER_BYTES,
    MAX_REQUEST_LINE,
    REPEAT_AFTER,
    TabletServer,
)


@pytest.fixture
def tablet() -> Iterator[TabletServer]:
    server = TabletServer().start()
    yield server
    server.stop()


def _connect(server: TabletServer, rcvbuf: int | None = None) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if rcvbuf:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    sock.settimeout(5)
    sock.connect(("127.0.0.1", server.port))
    return sock


def _raw(server: TabletServer, request: bytes) -> tuple[int, dict[str, str], bytes]:
    """Send bytes as they are, read to EOF: status, headers (lower-case names), body."""
    with _connect(server) as sock:
        sock.sendall(request)
        data = b""
        while chunk := sock.recv(65536):
            data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    headers = {k.strip().lower(): v.strip() for k, _, v in (line.partition(":") for line in lines[1:])}
    return int(lines[0].split()[1]), headers, body


def _get(server: TabletServer, target: str, method: str = "GET", extra: str = "") -> tuple[int, dict[str, str], bytes]:
    return _raw(server, f"{method} {target} HTTP/1.1\r\nHost: x\r\n{extra}\r\n".encode("latin-1"))


def _p(server: TabletServer, route: str = "") -> str:
    """The path of a route of the session's page: ``/<token>/route``."""
    return urlsplit(server.url).path + route


class _Stream:
    """A raw MJPEG client reading one part at a time."""

    def __init__(self, server: TabletServer, rcvbuf: int | None = None) -> None:
        self.sock = _connect(server, rcvbuf)
        self.sock.sendall(f"GET {_p(server, 'stream.mjpg')} HTTP/1.1\r\nHost: x\r\n\r\n".encode())
        self.file = self.sock.makefile("rb")
        self.status_line = self.file.readline().decode()
        self.headers = {}
        while (line := self.file.readline()) not in (b"\r\n", b""):
            name, _, value = line.decode().partition(":")
            self.headers[name.strip().lower()] = value.strip()

    def part(self) -> np.ndarray:
        boundary = self.file.readline()
        assert boundary == f"--{BOUNDARY}\r\n".encode(), boundary
        headers = {}
        while (line := self.file.readline()) != b"\r\n":
            name, _, value = line.decode().partition(":")
            headers[name.strip().lower()] = value.strip()
        assert headers["content-type"] == "image/jpeg"
        jpeg = self.file.read(int(headers["content-length"]))
        assert self.file.read(2) == b"\r\n"
        image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert image is not None, "part is not a JPEG"
        return image

    def new_part(self, previous: int) -> np.ndarray:
        """The next part that is not a repeat of the frame tagged ``previous``."""
        while _tag(image := self.part()) == previous:
            pass
        return image

    def close(self) -> None:
        self.file.close()
        self.sock.close()


def _tagged_frame(index: int, shape: tuple[int, int] = (320, 480), noise: bool = False) -> np.ndarray:
    """A frame whose top-left 64x64 block has grey level 8*index (readable after JPEG).

    The top-right block repeats it, clear of the overlay's rep label, for the page test.
    """
    rng = np.random.default_rng(index)
    frame = rng.integers(0, 256, (*shape, 3), dtype=np.uint8) if noise else np.full((*shape, 3), 30, np.uint8)
    frame[:64, :64] = frame[:64, -64:] = (8 * index) % 256
    return frame


def _tag(image: np.ndarray) -> int:
    return round(float(image[8:56, 8:56].mean()) / 8)


def _wait(predicate, timeout: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


# --- routes ---------------------------------------------------------------------------------------

def test_binds_loopback_on_an_ephemeral_port_by_default() -> None:
    with TabletServer() as a, TabletServer() as b:
        assert a.base_url == f"http://127.0.0.1:{a.port}/" and a.url.startswith(a.base_url)
        assert a.port != b.port and a.port > 0


def test_each_session_has_its_own_unguessable_token() -> None:
    with TabletServer() as a, TabletServer() as b:
        tokens = [urlsplit(s.url).path.strip("/") for s in (a, b)]
    assert tokens[0] != tokens[1] and all(len(t) >= 32 and "/" not in t for t in tokens)


def test_an_ipv6_loopback_host_gets_a_bracketed_url() -> None:
    if not socket.has_ipv6:
        pytest.skip("no IPv6 on this machine")
    try:
        server = TabletServer(host="::1").start()
    except OSError as exc:
        pytest.skip(f"cannot bind ::1: {exc}")
    try:
        assert server.url.startswith(f"http://[::1]:{server.port}/")
        with socket.create_connection(("::1", server.port), timeout=5) as sock:
            sock.sendall(f"GET {_p(server, 'status')} HTTP/1.0\r\n\r\n".encode())
            assert sock.recv(12) == b"HTTP/1.0 200"
    finally:
        server.stop()


def test_a_port_in_use_is_a_one_line_error(tablet: TabletServer) -> None:
    with pytest.raises(OSError, match=rf"^tablet: cannot listen on 127\.0\.0\.1:{tablet.port}: "):
        TabletServer(port=tablet.port).start()


def test_page_shows_the_live_view_and_loads_nothing_from_outside(tablet: TabletServer) -> None:
    code, headers, body = _get(tablet, _p(tablet))
    page = body.decode()
    assert code == 200 and headers["content-type"].startswith("text/html")
    assert '<img id="view" src="stream.mjpg"' in page
    assert 'id="rep"' in page and 'id="instruction"' in page
    assert "http:" not in page and "https:" not in page and "//" not in page.replace("<!--", "")
    assert "default-src 'none'" in headers["content-security-policy"]
    assert int(headers["content-length"]) == len(body)


def test_the_page_without_its_trailing_slash_is_redirected_to_it(tablet: TabletServer) -> None:
    code, headers, _ = _get(tablet, _p(tablet).rstrip("/"))
    assert code == 301 and headers["location"] == _p(tablet)


def test_status_reports_frames_rep_instruction_clients_and_extras(tablet: TabletServer) -> None:
    tablet.update(_tagged_frame(1), rep=2, instruction="Lower your hips", status_extra={"user": "ada"})
    tablet.update(_tagged_frame(2))
    code, headers, body = _get(tablet, _p(tablet, "status"))
    status = json.loads(body)
    assert code == 200 and headers["content-type"] == "application/json"
    assert status == {"frames": 2, "rep": 2, "instruction": "Lower your hips", "clients": 0,
                      "width": 480, "height": 320, "user": "ada"}


def test_status_extra_may_not_take_core_keys_or_hold_non_json(tablet: TabletServer) -> None:
    with pytest.raises(ValueError, match=r"^status_extra: keys \['frames'\]"):
        tablet.update(None, status_extra={"frames": 3})
    with pytest.raises(ValueError, match="^status_extra: not JSON"):
        tablet.update(None, status_extra={"error": float("nan")})
    assert tablet.status()["frames"] == 0


def test_a_frame_that_is_not_bgr_uint8_is_refused(tablet: TabletServer) -> None:
    with pytest.raises(ValueError, match="^frame_bgr:"):
        tablet.update(np.zeros((32, 32), np.float32))


# --- the token ------------------------------------------------------------------------------------

def _wrong_tokens(server: TabletServer) -> list[str]:
    token = urlsplit(server.url).path.strip("/")
    return ["", "status", "stream.mjpg", "index.html", token[:-1], token + "x", token.upper(), token[1:] + token[0],
            "%2e%2e", "*"]


@pytest.mark.parametrize("route", ["", "status", "stream.mjpg", "loaded"])
def test_without_the_token_or_with_a_wrong_one_it_is_403_nothing_streamed_and_counted(
        tablet: TabletServer, route: str, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="adapters.tablet")
    tablet.update(_tagged_frame(1), rep=3, instruction="secret")
    wrong = _wrong_tokens(tablet)
    for first in wrong:
        target = f"/{first}/{route}" if first not in ("*",) else first
        code, headers, body = _get(tablet, target)
        assert code == 403 and headers["cache-control"] == "no-store", target
        assert b"secret" not in body and b"\xff\xd8" not in body and len(body) < 64, target
    assert tablet.refused == len(wrong) and tablet.status()["clients"] == 0
    assert caplog.text.count("without the session's token") == len(wrong)
    assert urlsplit(tablet.url).path.strip("/") not in caplog.text


@pytest.mark.parametrize("route", ["", "status", "stream.mjpg"])
def test_every_answer_says_no_store(tablet: TabletServer, route: str) -> None:
    tablet.update(_tagged_frame(1))
    code, headers, _ = _get(tablet, _p(tablet, route), method="HEAD")
    assert code == 200 and headers["cache-control"] == "no-store"


@pytest.mark.parametrize("target", ["index.html", "status/", "favicon.ico", "stream.mjpg/x", "../status"])
def test_any_other_route_is_404(tablet: TabletServer, target: str) -> None:
    assert _get(tablet, _p(tablet, target))[0] == 404
    assert tablet.refused == 0


def test_the_favicon_browsers_ask_for_is_404_not_an_intruder(tablet: TabletServer) -> None:
    assert _get(tablet, "/favicon.ico")[0] == 404 and tablet.refused == 0


@pytest.mark.parametrize("target", [
    "/../etc/passwd", "/%2e%2e/", "/%2e%2e/%2e%2e/etc/passwd", "/..%2f..%2fetc%2fpasswd",
    "/stream.mjpg/../../etc/passwd", "/..\\..\\etc\\passwd", "http://127.0.0.1/../etc/passwd", "//status",
])
def test_path_traversal_finds_nothing(tablet: TabletServer, target: str) -> None:
    for path in (target, _p(tablet).rstrip("/") + target):
        code, _, body = _get(tablet, path)
        assert code in (403, 404) and b"root:" not in body


def test_the_ended_session_stops_streaming_and_answers_410(tablet: TabletServer) -> None:
    tablet.update(_tagged_frame(1))
    stream = _Stream(tablet)
    try:
        stream.part()
        tablet.end()
        stream.sock.settimeout(3)
        assert stream.file.read() is not None  # returns at EOF: the stream ended (else TimeoutError)
    finally:
        stream.close()
    for route in ("", "status", "stream.mjpg"):
        assert _get(tablet, _p(tablet, route))[0] == 410
    assert tablet.refused == 0  # the tablet's last polls are not intruders
    assert _get(tablet, "/status")[0] == 403


def test_a_probe_counts_once_and_an_unknown_one_is_refused(tablet: TabletServer) -> None:
    probe = tablet.probe()
    value = probe.url.rsplit("probe=", 1)[1]
    assert probe.url.startswith(tablet.url) and not probe.wait(0)
    extra = "User-Agent: Mozilla/5.0 (Linux; Android 5.1) Chrome/44\r\n"
    assert _get(tablet, _p(tablet, f"loaded?probe={value}"), extra=extra)[0] == 204
    assert probe.wait(0) and probe.user_agent.endswith("Chrome/44") and probe.client == "127.0.0.1"
    assert _get(tablet, _p(tablet, f"loaded?probe={value}"))[0] == 403  # one time only
    assert _get(tablet, _p(tablet, "loaded?probe=guessed"))[0] == 403
    assert _get(tablet, _p(tablet, "loaded?probe="))[0] == 204  # a session page load, no probe
    assert tablet.page_loads == 4


@pytest.mark.parametrize("method", ["POST", "PUT", "DELETE", "PATCH", "OPTIONS", "TRACE", "BREW"])
def test_methods_other_than_get_and_head_are_405(tablet: TabletServer, method: str) -> None:
    code, headers, _ = _get(tablet, _p(tablet, "status"), method=method)
    assert code == 405 and headers["allow"] == "GET, HEAD"


@pytest.mark.parametrize("route", ["", "status", "stream.mjpg"])
def test_head_sends_headers_without_a_body(tablet: TabletServer, route: str) -> None:
    tablet.update(_tagged_frame(1))
    code, headers, body = _get(tablet, _p(tablet, route), method="HEAD")
    assert code == 200 and body == b"" and "content-type" in headers


def test_an_oversized_request_line_is_414(tablet: TabletServer) -> None:
    assert _get(tablet, _p(tablet, "status?") + "a" * MAX_REQUEST_LINE)[0] == 414


def test_a_request_line_within_the_limit_is_served(tablet: TabletServer) -> None:
    query = "a" * (MAX_REQUEST_LINE - len(f"GET {_p(tablet, 'status?')} HTTP/1.1\r\n"))
    assert _get(tablet, _p(tablet, "status?") + query)[0] == 200


@pytest.mark.parametrize("headers", [
    f"X-Big: {'b' * MAX_HEADER_BYTES}\r\n",
    "".join(f"X-H{i}: {'h' * 90}\r\n" for i in range(MAX_HEADER_BYTES // 90)),
])
def test_oversized_headers_are_431(tablet: TabletServer, headers: str) -> None:
    assert _get(tablet, _p(tablet, "status"), extra=headers)[0] == 431


def test_headers_within_the_limit_are_served(tablet: TabletServer) -> None:
    assert _get(tablet, _p(tablet, "status"), extra=f"X-Big: {'b' * (MAX_HEADER_BYTES - 200)}\r\n")[0] == 200


@pytest.mark.parametrize("extra", ["Content-Length: 5\r\n", "Transfer-Encoding: chunked\r\n"])
def test_request_bodies_are_refused(tablet: TabletServer, extra: str) -> None:
    code, _, _ = _raw(tablet, f"GET {_p(tablet, 'status')} HTTP/1.1\r\nHost: x\r\n{extra}\r\nhello".encode())
    assert code == 413


# --- the MJPEG stream ------------------------------------------------------------------------------

def test_stream_parts_are_jpegs_of_the_frames_published(tablet: TabletServer) -> None:
    tablet.update(_tagged_frame(1))
    stream = _Stream(tablet)
    try:
        assert stream.status_line.startswith("HTTP/1.0 200")
        assert stream.headers["content-type"] == f"multipart/x-mixed-replace; boundary={BOUNDARY}"
        first = stream.part()
        assert first.shape == (320, 480, 3) and _tag(first) == 1
        assert tablet.status()["clients"] == 1
        for index in (2, 3, 4):
            tablet.update(_tagged_frame(index))
            assert _tag(stream.new_part(index - 1)) == index
    finally:
        stream.close()
    assert _wait(lambda: tablet.status()["clients"] == 0)


def test_a_held_frame_is_sent_once_more_so_browsers_show_it(tablet: TabletServer) -> None:
    tablet.update(_tagged_frame(5))
    stream = _Stream(tablet)
    try:
        started = time.monotonic()
        assert _tag(stream.part()) == 5
        assert _tag(stream.part()) == 5
        assert time.monotonic() - started >= REPEAT_AFTER * 0.9
        assert stream.file.readline() == f"--{BOUNDARY}\r\n".encode()  # sent ahead of the next part
        stream.sock.settimeout(REPEAT_AFTER * 4)
        with pytest.raises(TimeoutError):  # and no third copy
            stream.file.read(1)
    finally:
        stream.close()


def test_a_slow_client_skips_frames_and_gets_the_latest(tablet: TabletServer) -> None:
    stream = _Stream(tablet, rcvbuf=4096)
    try:
        assert _wait(lambda: tablet.status()["clients"] == 1)
        published = 30
        for index in range(1, published + 1):  # ~1 MB noise frames: socket buffers hold a few at most
            tablet.update(_tagged_frame(index, (800, 1280), noise=True))
        received = []
        while not received or received[-1] != published:
            received.append(_tag(stream.part()))
            assert len(received) <= published
        assert len(received) < published, received
        assert received == sorted(received)
    finally:
        stream.close()


def test_concurrent_updates_are_all_counted(tablet: TabletServer) -> None:
    def produce(offset: int) -> None:
        for i in range(20):
            tablet.update(_tagged_frame(offset + i), rep=i)

    threads = [threading.Thread(target=produce, args=(k * 20,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert tablet.status()["frames"] == 80


def _tablet_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("tablet-")]


def test_stop_ends_streams_idle_connections_and_threads() -> None:
    server = TabletServer().start()
    server.update(_tagged_frame(1))
    stream = _Stream(server)
    idle = _connect(server)  # connected, never sends a request
    try:
        stream.part()
        assert _wait(lambda: server.connections == 2)  # the stream and the idle one
        assert len(_tablet_threads()) == 1  # the server's loop
        started = time.monotonic()
        server.stop()
        assert time.monotonic() - started < 2.0
        assert _tablet_threads() == []
        stream.file.read()  # returns only at EOF: the stream ended (else TimeoutError)
        assert stream.file.read() == b""
        assert idle.recv(1) == b""
        with pytest.raises(ConnectionRefusedError):
            _connect(server)
        server.stop()  # idempotent
    finally:
        stream.close()
        idle.close()


def test_connections_past_the_limit_get_503() -> None:
    with TabletServer(max_connections=2) as server:
        held = [_connect(server), _connect(server)]
        try:
            code, _, _ = _get(server, _p(server, "status"))
            assert code == 503
        finally:
            for sock in held:
                sock.close()
        assert _wait(lambda: server.connections == 0)
        assert _get(server, _p(server, "status"))[0] == 200
