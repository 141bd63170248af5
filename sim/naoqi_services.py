"""The NAOqi services of the simulated Pepper, as strict as a real robot where the coach could go wrong.

Each class is registered under its NAOqi name on the simulator's qi session, with NAOqi's method
names, argument order and return types, and records every call on the owning
:class:`sim.pepper.SimulatedPepper`. What a real Pepper refuses, these refuse too (recorded in
``SimulatedPepper.refusals``):

- ``ALVideoDevice`` (:mod:`sim.video_device`): six subscriptions per name, kept until released,
  frames paced by the link (Wi-Fi by default);
- ``ALAutonomousLife.setState``: "interactive" and "safeguard" are states the robot enters itself;
- ``ALTextToSpeech``: only the installed languages (``getAvailableLanguages``).
"""
from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any
from urllib.parse import urlsplit

import qi

from adapters.gestures import ARM_JOINTS

if TYPE_CHECKING:
    from sim.pepper import SimulatedPepper

LIFE_STATES = ("solitary", "interactive", "disabled", "safeguard")
SELF_ENTERED_STATES = {
    "interactive": "the interactive state can only be entered when an Interactive Activity is focused",
    "safeguard": "the safeguard state is entered by the robot itself",
}
AUTONOMOUS_ABILITIES = ("AutonomousBlinking", "BackgroundMovement", "BasicAwareness",
                        "ListeningMovement", "SpeakingMovement")
HEAD_MOVERS = ("BackgroundMovement", "ListeningMovement", "SpeakingMovement")
"""Autonomous abilities that move the head while Autonomous Life runs (not in "disabled")."""
HEAD_JOINTS = ("HeadYaw", "HeadPitch")
BODY_JOINTS = ARM_JOINTS + HEAD_JOINTS + ("HipRoll", "HipPitch", "KneePitch")
WIFI_STATES = ("IDLE", "SCANNING", "DISCONNECTED", "CONNECTED")
HEAD_TABLET_HOST = "198.18.0.1"  # the head's address on its private link with the tablet


class Service:
    """Base of the simulated services: records calls on the owning SimulatedPepper."""

    _name = ""

    def __init__(self, pepper: SimulatedPepper) -> None:
        self._pepper = pepper

    @qi.nobind
    def _record(self, method: str, *args: Any) -> None:
        self._pepper._record(self._name, method, args)

    @qi.nobind
    def _refuse(self, method: str, args: tuple[Any, ...], reason: str) -> None:
        self._pepper._refused(self._name, method, args, reason)
        raise RuntimeError(f"{self._name}.{method}: {reason}")


class _TextToSpeech(Service):
    _name = "ALTextToSpeech"

    def __init__(self, pepper: SimulatedPepper) -> None:
        super().__init__(pepper)
        self._language = pepper.languages[0]

    @qi.nobind
    def _check(self, method: str, args: tuple[Any, ...], language: str) -> None:
        if language not in self._pepper.languages:
            self._refuse(method, args, f"language {language!r} is not installed "
                                       f"(installed: {', '.join(self._pepper.languages)})")

    @qi.bind(qi.Void, [qi.String])
    def say(self, text):
        self._record("say", text)
        self._pepper._speak()

    @qi.bind(qi.Void, [qi.String, qi.String], methodName="say")
    def say_in_language(self, text, language):
        self._record("say", text, language)
        self._check("say", (text, language), language)
        self._pepper._speak()

    @qi.bind(qi.Void, [qi.String])
    def setLanguage(self, language):
        self._record("setLanguage", language)
        self._check("setLanguage", (language,), language)
        self._language = language

    @qi.bind(qi.String, [])
    def getLanguage(self):
        self._record("getLanguage")
        return self._language

    @qi.bind(qi.List(qi.String), [])
    def getAvailableLanguages(self):
        self._record("getAvailableLanguages")
        return list(self._pepper.languages)

    @qi.bind(qi.Void, [])
    def stopAll(self):
        self._record("stopAll")


class _AnimatedSpeech(Service):
    _name = "ALAnimatedSpeech"

    @qi.bind(qi.Void, [qi.String])
    def say(self, text):
        self._record("say", text)
        self._pepper._speak()

    @qi.bind(qi.Void, [qi.String, qi.Dynamic], methodName="say")
    def say_with_configuration(self, text, configuration):
        self._record("say", text, configuration)
        mode = (configuration or {}).get("bodyLanguageMode", "contextual")
        if mode not in ("disabled", "random", "contextual"):
            raise RuntimeError(f"ALAnimatedSpeech.say: unknown bodyLanguageMode {mode!r}")
        self._pepper._speak()


class _Motion(Service):
    _name = "ALMotion"

    @qi.bind(qi.Void, [qi.Dynamic, qi.Dynamic, qi.Dynamic, qi.Bool])
    def angleInterpolation(self, names, angleLists, timeLists, isAbsolute):
        self._record("angleInterpolation", names, angleLists, timeLists, isAbsolute)
        names = [names] if isinstance(names, str) else list(names)
        unknown = [n for n in names if n not in BODY_JOINTS]
        if unknown:
            raise RuntimeError(f"ALMotion.angleInterpolation: unknown joint(s) {unknown}")
        if len(names) > 1 and (len(angleLists) != len(names) or len(timeLists) != len(names)):
            raise RuntimeError("ALMotion.angleInterpolation: one angle list and one time list per joint")
        if set(names) & set(HEAD_JOINTS):
            self._pepper.head_commanded += 1
        last = timeLists[-1] if isinstance(timeLists, list) else timeLists
        last = last[-1] if isinstance(last, list) else last
        self._pepper._busy(max(0.0, float(last)) * self._pepper.motion_time_scale)

    @qi.bind(qi.Void, [qi.Dynamic, qi.Dynamic])
    def setStiffnesses(self, names, stiffnesses):
        self._record("setStiffnesses", names, stiffnesses)

    @qi.bind(qi.Void, [])
    def wakeUp(self):
        self._record("wakeUp")
        self._pepper.awake = True

    @qi.bind(qi.Void, [])
    def rest(self):
        self._record("rest")
        self._pepper.awake = False

    @qi.bind(qi.Bool, [])
    def robotIsWakeUp(self):
        self._record("robotIsWakeUp")
        return self._pepper.awake


class _AnimationPlayer(Service):
    _name = "ALAnimationPlayer"

    @qi.bind(qi.Bool, [qi.String])
    def run(self, name):
        self._record("run", name)
        return True


class _TabletService(Service):
    """The tablet: shows a URL, and (with ``SimulatedPepper.tablet_browser``) really loads it when its
    Wi-Fi is connected or the page is served on the head's tablet link."""

    _name = "ALTabletService"

    @qi.nobind
    def _show(self, url: str | None) -> None:
        pepper = self._pepper
        pepper.tablet_url = url if url is not None else pepper.tablet_url
        pepper.tablet_visible = True
        host = urlsplit(pepper.tablet_url or "").hostname
        reachable = pepper.tablet_wifi == "CONNECTED" or host == HEAD_TABLET_HOST
        if pepper.tablet_browser is not None and pepper.tablet_url and reachable:
            threading.Thread(target=pepper.tablet_browser.show, args=(pepper.tablet_url,),
                             name="tablet-browser", daemon=True).start()

    @qi.bind(qi.Bool, [qi.String])
    def loadUrl(self, url):
        self._record("loadUrl", url)
        self._pepper.tablet_url = url
        return True

    @qi.bind(qi.Bool, [qi.String])
    def showWebview(self, url):
        self._record("showWebview", url)
        self._show(url)
        return True

    @qi.bind(qi.Bool, [], methodName="showWebview")
    def show_loaded_webview(self):
        self._record("showWebview")
        self._show(None)
        return True

    @qi.bind(qi.Bool, [])
    def hideWebview(self):
        self._record("hideWebview")
        self._pepper.tablet_visible = False
        if self._pepper.tablet_browser is not None:
            self._pepper.tablet_browser.hide()
        return True

    @qi.bind(qi.String, [])
    def getWifiStatus(self):
        self._record("getWifiStatus")
        return self._pepper.tablet_wifi


class _MemorySubscriber:
    """What ALMemory.subscriber(key) returns: an object whose ``signal`` fires with each new value."""

    def __init__(self) -> None:
        self.signal = qi.Signal("(m)")


class _Memory(Service):
    _name = "ALMemory"

    def __init__(self, pepper: SimulatedPepper) -> None:
        super().__init__(pepper)
        self._data: dict[str, Any] = {}
        self._subscribers: dict[str, _MemorySubscriber] = {}
        self._lock = threading.Lock()

    @qi.bind(qi.Object, [qi.String])
    def subscriber(self, key):
        self._record("subscriber", key)
        with self._lock:
            return self._subscribers.setdefault(key, _MemorySubscriber())

    @qi.bind(qi.Void, [qi.String, qi.Dynamic])
    def raiseEvent(self, key, value):
        self._record("raiseEvent", key, value)
        self._raise(key, value)

    @qi.bind(qi.Void, [qi.String, qi.Dynamic])
    def insertData(self, key, value):
        self._record("insertData", key, value)
        with self._lock:
            self._data[key] = value

    @qi.bind(qi.Dynamic, [qi.String])
    def getData(self, key):
        self._record("getData", key)
        with self._lock:
            if key not in self._data:
                raise RuntimeError(f"ALMemory.getData: no data for key {key!r}")
            return self._data[key]

    @qi.nobind
    def _raise(self, key: str, value: Any) -> None:
        with self._lock:
            self._data[key] = value
            sub = self._subscribers.get(key)
        if sub is not None:
            sub.signal(value)


class _BasicAwareness(Service):
    """ALBasicAwareness as on NAOqi 2.9: setEnabled/isEnabled."""

    _name = "ALBasicAwareness"

    @qi.bind(qi.Void, [qi.Bool])
    def setEnabled(self, enabled):
        self._record("setEnabled", enabled)
        self._pepper.awareness_enabled = bool(enabled)

    @qi.bind(qi.Bool, [])
    def isEnabled(self):
        self._record("isEnabled")
        return self._pepper.awareness_enabled


class _BasicAwareness25(_BasicAwareness):
    """ALBasicAwareness as on NAOqi 2.5: setEnabled/isEnabled, and the deprecated start/stop."""

    @qi.bind(qi.Void, [])
    def startAwareness(self):
        self._record("startAwareness")
        self._pepper.awareness_enabled = True

    @qi.bind(qi.Void, [])
    def stopAwareness(self):
        self._record("stopAwareness")
        self._pepper.awareness_enabled = False

    @qi.bind(qi.Bool, [])
    def isAwarenessRunning(self):
        self._record("isAwarenessRunning")
        return self._pepper.awareness_enabled


class _AutonomousLife(Service):
    _name = "ALAutonomousLife"

    @qi.bind(qi.String, [])
    def getState(self):
        self._record("getState")
        return self._pepper.life_state

    @qi.bind(qi.Void, [qi.String])
    def setState(self, state):
        self._record("setState", state)
        if state not in LIFE_STATES:
            raise RuntimeError(f"ALAutonomousLife.setState: unknown state {state!r}")
        if state in SELF_ENTERED_STATES:
            self._refuse("setState", (state,), SELF_ENTERED_STATES[state])
        self._pepper.life_state = state
        self._pepper.awake = state != "disabled"  # leaving life rests the robot; starting it wakes it

    @qi.bind(qi.Bool, [qi.String])
    def getAutonomousAbilityEnabled(self, name):
        self._record("getAutonomousAbilityEnabled", name)
        return self._ability(name)

    @qi.bind(qi.Void, [qi.String, qi.Bool])
    def setAutonomousAbilityEnabled(self, name, enabled):
        self._record("setAutonomousAbilityEnabled", name, enabled)
        self._ability(name)
        self._pepper.abilities[name] = bool(enabled)
        if name == "BasicAwareness":  # the ability drives ALBasicAwareness, as on the robot
            self._pepper.awareness_enabled = bool(enabled)

    @qi.nobind
    def _ability(self, name: str) -> bool:
        if name not in self._pepper.abilities:
            raise RuntimeError(f"ALAutonomousLife: unknown autonomous ability {name!r}")
        return self._pepper.abilities[name]


class _Battery(Service):
    _name = "ALBattery"

    @qi.bind(qi.Int32, [])
    def getBatteryCharge(self):
        self._record("getBatteryCharge")
        return int(self._pepper.battery_percent)


class _System(Service):
    _name = "ALSystem"

    @qi.bind(qi.String, [])
    def systemVersion(self):
        self._record("systemVersion")
        return self._pepper.system_version


COMMON_SERVICES = (_TextToSpeech, _AnimatedSpeech, _Motion, _AnimationPlayer, _Memory, _AutonomousLife, _Battery,
                   _System)
ONLY_25 = (_TabletService, _BasicAwareness25)
ONLY_29 = (_BasicAwareness,)  # no ALTabletService on a 2.9 Pepper
