"""The qi link to a NAOqi robot: URLs, login, connection with backoff, calls awaited on asyncio.

Every NAOqi call is made with ``_async=True`` and its ``qi.Future`` awaited on the asyncio loop (the
future's callback runs on a qi thread and hands the outcome over with ``call_soon_threadsafe``).
The link is opened with bounded exponential backoff. When it drops, a call is retried once after
reconnecting, unless it may already have reached the robot (see :data:`RETRY_UNSENT`).

NAOqi 2.5 listens on ``tcp://HOST:9559`` with no login. NAOqi 2.9 accepts outside clients only on
``tcps://HOST:9503`` (TLS) with a login: user ``nao`` and the robot's password, from the URL's
user-info, the arguments, or ``NAOQI_USER``/``NAOQI_TOKEN`` -- never logged. libqi encrypts a
``tcps`` link but does not verify the robot's certificate (2.9 robots carry a self-signed one, and
libqi checks peers only in its mutual-TLS ``tcpsm`` mode): the link is private against listeners,
not against a machine impersonating the robot. :func:`certificate_fingerprint` reads the
certificate so a person can compare it with the robot's own (``coach doctor`` prints it).
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
import os
import socket
import ssl
from collections.abc import Awaitable, Callable
from typing import Any
from urllib.parse import unquote, urlsplit

import qi

from adapters.robot import RobotConnectionError, RobotError

logger = logging.getLogger(__name__)


def quiet_qi_logs() -> None:
    """libqi logs every service (un)registration at info level on stdout; keep warnings and
    errors. ``QI_LOG_LEVEL=info`` (or debug) in the environment brings the rest back."""
    level = os.environ.get("QI_LOG_LEVEL", "warning").upper()
    qi.logging.setLevel(getattr(qi.logging, level, qi.logging.WARNING))


quiet_qi_logs()

ENV_USER, ENV_TOKEN = "NAOQI_USER", "NAOQI_TOKEN"
DEFAULT_PORTS = {"tcp": 9559, "tcps": 9503}
DEFAULT_USER = "nao"
LOGIN_HINT = "tcps://nao:PASSWORD@HOST:9503, or NAOQI_USER/NAOQI_TOKEN"

# How a call may be re-issued after a link drop.
RETRY_ALWAYS = "always"  # harmless to repeat (queries, settings, tablet)
RETRY_UNSENT = "unsent"  # only if it never left this process (speech, gestures)
RETRY_NEVER = "never"  # only on the link there is, never after a reconnect: the caller re-issues it
# itself (a camera frame, with a handle of the new link)


class QiCallError(Exception):
    """A qi future finished with an error (its text is the NAOqi error message)."""


class RobotLoginError(RobotConnectionError):
    """The robot closed the link at the login: wrong or missing credentials (not retried)."""


def split_url(url: str) -> tuple[str, str | None, str | None]:
    """``"[tcp[s]://][user[:token]@]host[:port]"`` -> (clean qi URL, user, token); ValueError if malformed."""
    if not isinstance(url, str) or not url.strip():
        raise ValueError("robot url must be a non-empty string like tcp://HOST:9559")
    text = url.strip() if "://" in url else f"tcp://{url.strip()}"
    parts = urlsplit(text)
    if parts.scheme not in DEFAULT_PORTS:
        raise ValueError(f"robot url {redact_url(url)!r}: scheme must be tcp or tcps")
    try:
        port = parts.port or DEFAULT_PORTS[parts.scheme]
    except ValueError:
        raise ValueError(f"robot url {redact_url(url)!r}: port is not a number in [0, 65535]") from None
    if not parts.hostname:
        raise ValueError(f"robot url {redact_url(url)!r}: no host")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise ValueError(f"robot url {redact_url(url)!r}: a robot url has no path, query or fragment")
    host = f"[{parts.hostname}]" if ":" in parts.hostname else parts.hostname
    user = unquote(parts.username) if parts.username else None
    token = unquote(parts.password) if parts.password else None
    return f"{parts.scheme}://{host}:{port}", user, token


def redact_url(url: str) -> str:
    """``url`` without any user-info, safe to log."""
    scheme, sep, rest = str(url).rpartition("://")
    return f"{scheme}{sep}{rest.rpartition('@')[2]}"


def url_host(url: str) -> str:
    """The host of a clean robot URL (no brackets)."""
    return urlsplit(url).hostname or ""


def certificate_fingerprint(url: str, timeout: float = 5.0) -> str:
    """SHA-256 of the certificate a ``tcps`` robot presents (hex), read without verifying it."""
    parts = urlsplit(url)
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    context.check_hostname = False
    context.verify_mode = ssl.CERT_NONE
    with socket.create_connection((parts.hostname, parts.port), timeout=timeout) as raw:
        with context.wrap_socket(raw, server_hostname=parts.hostname) as tls:
            der = tls.getpeercert(binary_form=True)
    return hashlib.sha256(der).hexdigest()


class _UserTokenAuthenticator:
    """libqi client authenticator: ``initialAuthData`` returns the NAOqi 2.9 user/token pair."""

    def __init__(self, user: str, token: str) -> None:
        self._user, self._token = user, token

    def initialAuthData(self) -> dict[str, str]:
        return {"user": self._user, "token": self._token}

    def __repr__(self) -> str:
        return "<user/token authenticator (redacted)>"


class _AuthenticatorFactory:
    """What ``qi.Session.setClientAuthenticatorFactory`` takes: ``newAuthenticator()`` per connection."""

    def __init__(self, user: str, token: str) -> None:
        self.user, self._token = user, token
        self.created = 0

    def newAuthenticator(self) -> _UserTokenAuthenticator:
        self.created += 1
        return _UserTokenAuthenticator(self.user, self._token)

    def __repr__(self) -> str:
        return "<authenticator factory (redacted)>"


Hook = Callable[[], Awaitable[None]]


class NaoqiLink:
    """One robot's qi session, made again when it drops.

    ``attempts`` connection tries with delays ``backoff * 2**i`` capped at ``max_backoff`` seconds.
    ``on_connected`` hooks run after each fresh session (what a new link lacks: subscriptions,
    settings); ``before_drop`` hooks run while a link being replaced still answers.
    """

    def __init__(self, url: str, *, user: str | None = None, token: str | None = None,
                 loop: asyncio.AbstractEventLoop | None = None, attempts: int = 5, backoff: float = 0.2,
                 max_backoff: float = 5.0, connect_timeout: float = 10.0) -> None:
        self.url, url_user, url_token = split_url(url)
        if attempts < 1:
            raise ValueError(f"attempts={attempts} must be at least 1")
        if backoff < 0 or max_backoff < 0 or connect_timeout <= 0:
            raise ValueError("backoff and max_backoff must be >= 0 and connect_timeout > 0")
        user = user or url_user or os.environ.get(ENV_USER) or None
        token = token or url_token or os.environ.get(ENV_TOKEN) or None
        self._auth = _AuthenticatorFactory(user or DEFAULT_USER, token or "") if (user or token) else None
        self.loop = loop
        self._attempts, self._backoff, self._max_backoff = attempts, backoff, max_backoff
        self.connect_timeout = connect_timeout
        self.session: Any = None
        self.generation = 0  # how many sessions were made: a handle of an older one is stale
        self.on_connected: list[Hook] = []
        self.before_drop: list[Hook] = []
        self._proxies: dict[str, Any] = {}
        self._lock = asyncio.Lock()
        self.closed = False

    @property
    def scheme(self) -> str:
        return self.url.split("://", 1)[0]

    @property
    def authenticated(self) -> bool:
        return self._auth is not None

    def __repr__(self) -> str:
        return f"NaoqiLink({self.url!r}, auth={'on' if self._auth else 'off'})"

    async def wait(self, future: Any, what: str) -> Any:
        """Await a ``qi.Future`` on our loop; cancelling the await cancels the future."""
        loop = self.loop
        done: asyncio.Future[Any] = loop.create_future()

        def settle(value: Any, error: str | None) -> None:
            if done.done():
                return
            if error is None:
                done.set_result(value)
            else:
                done.set_exception(QiCallError(error))

        def on_ready(f: Any) -> None:  # runs on a qi thread
            try:
                if f.isCanceled():
                    outcome = (None, f"{what} was cancelled")
                elif f.hasError():
                    outcome = (None, f.error())
                else:
                    outcome = (f.value(), None)
            except Exception as exc:  # noqa: BLE001 - any qi failure becomes the call's error
                outcome = (None, str(exc))
            try:
                loop.call_soon_threadsafe(settle, *outcome)
            except RuntimeError:  # loop already closed: nobody is waiting any more
                pass

        future.addCallback(on_ready)
        try:
            return await done
        except asyncio.CancelledError:
            future.cancel()
            raise

    def connected(self) -> bool:
        return self.session is not None and self.session.isConnected()

    async def connect(self) -> None:
        """Open the link, trying ``attempts`` times with exponential backoff; then the hooks."""
        if self.closed:
            raise RobotError(f"robot at {self.url} is closed")
        if self.loop is None:
            self.loop = asyncio.get_running_loop()
        async with self._lock:
            if self.connected():
                return
            await self._connect_locked()
        for hook in list(self.on_connected):
            await hook()

    async def _connect_locked(self) -> None:
        await self._drop_session()
        last = ""
        for attempt in range(self._attempts):
            if attempt:
                delay = min(self._max_backoff, self._backoff * 2 ** (attempt - 1))
                logger.info("retrying %s in %.2f s (attempt %d of %d)", self.url, delay, attempt + 1, self._attempts)
                await asyncio.sleep(delay)
            session = qi.Session()
            if self._auth is not None:
                session.setClientAuthenticatorFactory(self._auth)
            try:
                await asyncio.wait_for(self.wait(session.connect(self.url, _async=True), "connect"),
                                       self.connect_timeout)
            except (asyncio.TimeoutError, QiCallError, RuntimeError) as exc:
                last = str(exc) or "timed out"
                logger.warning("cannot reach robot at %s: %s", self.url, last)
                self._close_quietly(session)
                if self.scheme == "tcps" and "disconnected" in last.lower():
                    raise RobotLoginError(self._login_refused()) from None
                continue
            self.session = session
            self.generation += 1
            logger.info("connected to robot at %s%s", self.url, " (authenticated)" if self._auth else "")
            return
        raise RobotConnectionError(f"robot at {self.url}: no connection after {self._attempts} attempts "
                                   f"({last}){self._hint(last)}")

    def _login_refused(self) -> str:
        if self._auth is None:
            return f"robot at {self.url} closed the link at the login: NAOqi 2.9 needs a login ({LOGIN_HINT})"
        return (f"robot at {self.url} refused the login of user {self._auth.user!r}: check the password "
                f"({LOGIN_HINT})")

    def _hint(self, error: str) -> str:
        text = error.lower()
        if self.scheme == "tcp" and ("refused" in text or "disconnected" in text):
            return f"; a NAOqi 2.9 robot accepts only {LOGIN_HINT.split(',')[0]}"
        if self.scheme == "tcps" and ("truncated" in text or "handshake" in text or "wrong version" in text):
            return "; no TLS on this port: a NAOqi 2.5 robot listens on tcp://HOST:9559"
        return ""

    async def _drop_session(self) -> None:
        session = self.session
        if session is not None and session.isConnected():
            for hook in list(self.before_drop):
                try:
                    await asyncio.wait_for(hook(), self.connect_timeout)
                except (asyncio.TimeoutError, RobotError, QiCallError, RuntimeError) as exc:
                    logger.debug("robot at %s: cleanup before a new link: %s", self.url, exc)
        self.session = None
        self._proxies.clear()
        if session is not None:
            self._close_quietly(session)

    @staticmethod
    def _close_quietly(session: Any) -> None:
        try:
            session.close(_async=True)
        except RuntimeError:
            pass

    async def ensure(self) -> Any:
        """The live session, reconnecting first if the link dropped."""
        if self.closed:
            raise RobotError(f"robot at {self.url} is closed")
        if not self.connected():
            if self.session is not None:
                logger.warning("link to robot at %s lost; reconnecting", self.url)
            await self.connect()
        return self.session

    async def proxy(self, service: str) -> Any:
        """The session's proxy for ``service`` (raises QiCallError if the robot has none)."""
        proxy = self._proxies.get(service)
        if proxy is None:
            if self.session is None:
                raise QiCallError("not connected")
            proxy = await self.wait(self.session.service(service, _async=True), service)
            self._proxies[service] = proxy
        return proxy

    async def call_once(self, service: str, method: str, *args: Any) -> Any:
        """``service.method(*args)`` on the current link, no reconnection (cleanup of a link ending)."""
        session = self.session
        proxy = await self.proxy(service)
        if self.session is not session:  # re-made while the proxy was fetched: not this call's link
            raise QiCallError("not connected: the link was re-made")
        return await self.wait(getattr(proxy, method)(*args, _async=True), f"{service}.{method}")

    async def call(self, service: str, method: str, *args: Any, retry: str = RETRY_ALWAYS) -> Any:
        """Call ``service.method(*args)`` on the robot; see the module docstring for retries."""
        for attempt in (0, 1):
            if retry == RETRY_NEVER:  # it belongs to the link there is: never a reconnect first
                session = self.session
                if session is None or not session.isConnected():
                    raise RobotConnectionError(f"{service}.{method}: link to robot at {self.url} lost; not sent")
            else:
                session = await self.ensure()
            try:
                return await self.call_once(service, method, *args)
            except AttributeError:
                raise RobotError(f"{service}.{method}: not offered by the robot at {self.url}") from None
            except (QiCallError, RuntimeError) as exc:
                text = str(exc)
                unsent = "not connected" in text.lower()
                if session.isConnected() and not unsent:
                    raise RobotError(f"{service}.{method}: {text}") from None
                await self._drop_session()
                if attempt or not (retry == RETRY_ALWAYS or (retry == RETRY_UNSENT and unsent)):
                    raise RobotConnectionError(
                        f"{service}.{method}: link to robot at {self.url} lost ({text}); not repeated") from None
                logger.warning("%s.%s: link to robot at %s lost (%s); reconnecting and retrying once",
                               service, method, self.url, text)
        raise AssertionError("unreachable")

    async def services(self) -> list[str]:
        """Names of the services the robot offers."""
        session = await self.ensure()
        infos = await self.wait(session.services(_async=True), "services")
        return sorted(str(i["name"]) for i in infos)

    async def has_service(self, service: str) -> bool:
        await self.ensure()
        try:
            await self.proxy(service)
        except QiCallError:
            return False
        return True

    async def close(self) -> None:
        """Close the session; the link is unusable afterwards."""
        if self.closed:
            return
        self.closed = True
        session, self.session = self.session, None
        self._proxies.clear()
        if session is not None:
            try:
                await asyncio.wait_for(self.wait(session.close(_async=True), "close"), self.connect_timeout)
            except (asyncio.TimeoutError, QiCallError, RuntimeError) as exc:
                logger.warning("robot at %s: close: %s", self.url, exc)
