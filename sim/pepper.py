"""A simulated Pepper: the NAOqi services the coach uses, served over the real qi protocol on loopback.

``SimulatedPepper().start()`` opens a standalone qi session (its own service directory) on a
private loopback port, registers the services of :mod:`sim.naoqi_services` under their NAOqi
names, and puts a :class:`sim.qi_gateway.QiGateway` in front: that is the port clients dial
(:attr:`SimulatedPepper.url`). Two profiles, as the robots in the field:

- ``naoqi_version="2.5"`` (default): ``tcp://127.0.0.1:PORT``, no login, ``ALTabletService``;
- ``"2.9"``: ``tcps://`` with a fresh self-signed certificate and a login (``credentials``,
  :attr:`login_url`), no ``ALTabletService``.

Every call a client makes is recorded in ``calls``, every refusal a real robot would make in
``refusals``. The camera serves frames from a frame-source callable (plain grey 480x320 by
default) fitted into the subscribed resolution, at the rate the link allows (``link``: a name of
:data:`sim.video_device.LINK_RATES`, realistic Wi-Fi by default, or ``{resolution: fps}``);
``frames_head_moving`` counts frames taken while something could move the head (the camera's
place) -- awareness, or the autonomous abilities while Autonomous Life runs.
"""

from __future__ import annotations

import gc
import hashlib
import logging
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import numpy as np
import qi

from adapters.naoqi_link import quiet_qi_logs
from adapters.robot import grey_frame
from adapters.frames import fit_frame
from sim.naoqi_services import (
    AUTONOMOUS_ABILITIES,
    COMMON_SERVICES,
    HEAD_MOVERS,
    ONLY_25,
    ONLY_29,
    WIFI_STATES,
    Service,
)
from sim.qi_gateway import QiGateway, self_signed_context
from sim.video_device import LINK_RATES, RESOLUTIONS, VideoDevice

if TYPE_CHECKING:
    from typing import Self

logger = logging.getLogger(__name__)

quiet_qi_logs()

QI_RELEASE_GRACE_S = 0.1
VERSIONS = {"2.5": "2.5.10.7", "2.9": "2.9.5.172"}
DEFAULT_LANGUAGES = ("English", "French", "German", "Japanese")
DEFAULT_CREDENTIALS = ("nao", "simulated-pepper-password")

FrameSource = Callable[[], np.ndarray]
SERVICES = {"2.5": COMMON_SERVICES + (VideoDevice,) + ONLY_25, "2.9": COMMON_SERVICES + (VideoDevice,) + ONLY_29}


class TabletBrowser(Protocol):
    """What loads the tablet's page in the simulation (a real headless browser in the tests)."""

    def show(self, url: str) -> None: ...

    def hide(self) -> None: ...


class Call(NamedTuple):
    """One recorded NAOqi call: service name, method name, arguments as received, monotonic time."""

    service: str
    method: str
    args: tuple[Any, ...]
    time: float


class Refusal(NamedTuple):
    """A call a real Pepper refuses: ``Service.method``, its arguments, why."""

    call: str
    args: tuple[Any, ...]
    reason: str


def _link_rates(link: str | Mapping[int, float]) -> dict[int, float]:
    if isinstance(link, str):
        if link not in LINK_RATES:
            raise ValueError(f"link {link!r} must be one of {sorted(LINK_RATES)} or {{resolution: fps}}")
        return dict(LINK_RATES[link])
    rates = {int(r): float(fps) for r, fps in dict(link).items()}
    if set(rates) != set(RESOLUTIONS) or not all(fps > 0 for fps in rates.values()):
        raise ValueError(f"link rates {rates} must give a positive fps for each resolution {sorted(RESOLUTIONS)}")
    return rates


class SimulatedPepper:
    """A Pepper made of NAOqi services on a standalone qi session, reached through a loopback gateway.

    ``port=0`` takes an ephemeral port; :attr:`url` gives the one actually bound. ``speech_seconds``
    is how long each say takes; ``motion_time_scale`` multiplies gesture keyframe times (0: instant).
    The robot-side state (``awareness_enabled``, ``life_state``, ``abilities``, ``awake``,
    ``tablet_url``, ``tablet_wifi``, ``battery_percent``, ``languages``, ``camera_subscribers``) can
    be set before a test and read after it.
    """

    def __init__(self, port: int = 0, *, frame_source: FrameSource | None = None,
                 speech_seconds: float = 0.0, motion_time_scale: float = 0.0, naoqi_version: str = "2.5",
                 link: str | Mapping[int, float] = "wifi", languages: Sequence[str] = DEFAULT_LANGUAGES,
                 tablet_wifi: str = "CONNECTED", tablet_browser: TabletBrowser | None = None,
                 battery_percent: int = 78, credentials: tuple[str, str] = DEFAULT_CREDENTIALS) -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"port {port} must lie in [0, 65535]")
        if naoqi_version not in VERSIONS:
            raise ValueError(f"naoqi_version {naoqi_version!r} must be one of {sorted(VERSIONS)}")
        if tablet_wifi not in WIFI_STATES:
            raise ValueError(f"tablet_wifi {tablet_wifi!r} must be one of {WIFI_STATES}")
        if not languages:
            raise ValueError("languages: a robot has at least one TTS language")
        self.naoqi_version, self.system_version = naoqi_version, VERSIONS[naoqi_version]
        self.link_rates = _link_rates(link)
        self.link_name = link if isinstance(link, str) else "custom"
        self.frame_source = frame_source or grey_frame
        self.speech_seconds = speech_seconds
        self.motion_time_scale = motion_time_scale
        self.languages = list(languages)
        self.credentials = credentials
        self.calls: list[Call] = []
        self.refusals: list[Refusal] = []
        self.awareness_enabled = True
        self.life_state = "solitary"
        self.abilities = dict.fromkeys(AUTONOMOUS_ABILITIES, True)
        self.awake = True
        self.tablet_url: str | None = None
        self.tablet_visible = False
        self.tablet_wifi = tablet_wifi
        self.tablet_browser = tablet_browser
        self.battery_percent = battery_percent
        self.camera_subscribers: dict[str, Any] = {}
        self.camera_available = True  # False: subscribeCamera answers an empty handle, as a robot whose camera failed
        self.on_call: Callable[[Call], None] | None = None  # runs inside each call, before it acts: a test's fault
        self.frames_served = self.frames_head_moving = self.head_commanded = 0
        self.certificate_sha256: str | None = None
        self._port = port
        self._lock = threading.Lock()
        self._session: Any = None
        self._gateway: QiGateway | None = None
        self._url: str | None = None
        self._services: dict[str, Service] = {}
        self._stopping = threading.Event()
        self._idle = threading.Condition()
        self._in_flight = 0

    @property
    def tls(self) -> bool:
        return self.naoqi_version == "2.9"

    @property
    def url(self) -> str:
        """``tcp://127.0.0.1:PORT`` (2.5) or ``tcps://127.0.0.1:PORT`` (2.9) of the running simulator."""
        if self._url is None:
            raise RuntimeError("SimulatedPepper is not started")
        return self._url

    @property
    def login_url(self) -> str:
        """:attr:`url` with the login in it on 2.9 (``tcps://nao:PASSWORD@127.0.0.1:PORT``)."""
        if not self.tls:
            return self.url
        scheme, rest = self.url.split("://", 1)
        return f"{scheme}://{self.credentials[0]}:{self.credentials[1]}@{rest}"

    @property
    def port(self) -> int:
        return int(self.url.rsplit(":", 1)[1])

    @property
    def refused_logins(self) -> int:
        return self._gateway.refused_logins if self._gateway is not None else 0

    @property
    def service_names(self) -> list[str]:
        return [cls._name for cls in SERVICES[self.naoqi_version]]

    def start(self) -> Self:
        """Listen on loopback and register the services; returns self."""
        if self._session is not None:
            raise RuntimeError("SimulatedPepper already started")
        self._stopping.clear()
        tls = None
        if self.tls:
            tls, der = self_signed_context()
            self.certificate_sha256 = hashlib.sha256(der).hexdigest()
        session = qi.Session()
        session.listenStandalone("tcp://127.0.0.1:0")
        endpoints = [e for e in session.endpoints() if e.startswith("tcp://127.0.0.1:")]
        if not endpoints:
            session.close()
            raise RuntimeError(f"SimulatedPepper: no loopback endpoint in {session.endpoints()}")
        for cls in SERVICES[self.naoqi_version]:
            service = cls(self)
            session.registerService(cls._name, service)
            self._services[cls._name] = service
        try:
            self._gateway = QiGateway(("127.0.0.1", int(endpoints[0].rsplit(":", 1)[1])), port=self._port, tls=tls,
                                      credentials=self.credentials if self.tls else None).start()
        except Exception:
            session.close()
            self._services.clear()
            raise
        self._session = session
        self._url = f"{'tcps' if self.tls else 'tcp'}://127.0.0.1:{self._gateway.port}"
        logger.info("simulated Pepper (NAOqi %s) listening on %s", self.naoqi_version, self._url)
        return self

    def stop(self) -> None:
        """Cut the clients' links and close the session; recorded calls stay readable."""
        session, self._session = self._session, None
        gateway, self._gateway = self._gateway, None
        if gateway is not None:
            gateway.stop()  # first, so replies of calls cut short below never reach a client
        self._stopping.set()  # calls waiting on the camera or speech return at once
        if session is not None:
            session.close()
            with self._idle:  # let calls cut short by the stop return before the process moves on
                self._idle.wait_for(lambda: self._in_flight == 0, timeout=5.0)
            logger.info("simulated Pepper on %s stopped", self._url)
        self._services.clear()
        if session is not None:
            # libqi releases the objects it served (ALMemory subscribers...) on its own event loop
            # after the close; let that happen now, while Python can still take them back: a
            # release during interpreter shutdown aborts the process ("terminate called ...").
            del session
            gc.collect()
            time.sleep(QI_RELEASE_GRACE_S)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def drop_links(self) -> int:
        """Cut every client's link while the robot keeps running (a Wi-Fi drop); how many were cut."""
        if self._gateway is None:
            raise RuntimeError("SimulatedPepper is not started")
        return self._gateway.drop_links()

    def touch_head(self, key: str = "FrontTactilTouched", value: float = 1.0) -> None:
        """Press a head sensor: raise the ALMemory event ``key`` with ``value`` to its subscribers."""
        memory = self._services.get("ALMemory")
        if memory is None:
            raise RuntimeError("SimulatedPepper is not started")
        memory._raise(key, value)

    def calls_to(self, service: str | None = None, method: str | None = None) -> list[Call]:
        """The recorded calls, filtered by service and/or method name."""
        with self._lock:
            return [c for c in self.calls
                    if (service is None or c.service == service) and (method is None or c.method == method)]

    def subscribed_keys(self) -> list[str]:
        """ALMemory keys some client holds a subscriber for."""
        memory = self._services.get("ALMemory")
        return sorted(memory._subscribers) if memory is not None else []

    def head_moving(self) -> bool:
        """Whether something autonomous may move the head (and the camera in it) now."""
        if not self.awake:
            return False
        return self.awareness_enabled or (self.life_state != "disabled"
                                          and any(self.abilities.get(a) for a in HEAD_MOVERS))

    def link_rate(self, resolution: int) -> float:
        return self.link_rates[resolution]

    def _record(self, service: str, method: str, args: tuple[Any, ...]) -> None:
        call = Call(service, method, args, time.monotonic())
        with self._lock:
            self.calls.append(call)
        if self.on_call is not None:
            self.on_call(call)

    def _refused(self, service: str, method: str, args: tuple[Any, ...], reason: str) -> None:
        logger.info("simulated Pepper refused %s.%s%r: %s", service, method, args, reason)
        with self._lock:
            self.refusals.append(Refusal(f"{service}.{method}", args, reason))

    def _speak(self) -> None:
        self._busy(self.speech_seconds)

    def _busy(self, seconds: float) -> None:
        """Take ``seconds`` like a real say or motion would; cut short by :meth:`stop`."""
        if seconds <= 0:
            return
        with self._idle:
            self._in_flight += 1
        try:
            self._stopping.wait(seconds)
        finally:
            with self._idle:
                self._in_flight -= 1
                self._idle.notify_all()

    def _camera_frame(self, resolution: int) -> np.ndarray:
        frame = np.asarray(self.frame_source())
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise RuntimeError(f"frame source gave {frame.shape} {frame.dtype}, expected (H, W, 3) uint8 BGR")
        with self._lock:
            self.frames_served += 1
            self.frames_head_moving += self.head_moving()
        return fit_frame(frame, *RESOLUTIONS[resolution])
