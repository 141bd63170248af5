"""The simulated Pepper's ``ALVideoDevice``: its camera, as strict as a real one.

At most six subscriptions per name (``name``, ``name_1`` .. ``name_5``); the seventh, or any when the
camera is unavailable, gets the empty handle NAOqi answers then. A subscription is kept until it is
unsubscribed, even when its client has gone. ``getImageRemote`` is paced by the link
(:data:`LINK_RATES`, Softbank's table of remote frame rates per resolution: over Wi-Fi about 11 fps at
kQVGA and 2.5 at kVGA), all subscribers sharing it, and by the frame rate each subscription asked for.
"""
from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING

import numpy as np
import qi

from sim.naoqi_services import Service

if TYPE_CHECKING:
    from sim.pepper import SimulatedPepper

# ALVideoDevice constants (NAOqi vision definitions).
K_TOP_CAMERA, K_BOTTOM_CAMERA, K_DEPTH_CAMERA = 0, 1, 2
RESOLUTIONS = {0: (160, 120), 1: (320, 240), 2: (640, 480), 3: (1280, 960)}  # kQQVGA .. k4VGA
K_RGB_COLOR_SPACE, K_BGR_COLOR_SPACE = 11, 13
CAMERA_MAX_FPS = 30.0
SUBSCRIPTIONS_PER_NAME = 6
LINK_LATENCY_S = 0.005  # the quickest answer to a frame request

LINK_RATES: dict[str, dict[int, float]] = {
    "wifi": {0: 30.0, 1: 11.0, 2: 2.5, 3: 0.5},
    "ethernet": {0: 30.0, 1: 30.0, 2: 12.0, 3: 3.0},  # 100 Mb/s
    "gigabit": {0: 30.0, 1: 30.0, 2: 30.0, 3: 10.0},
    "local": {0: 30.0, 1: 30.0, 2: 30.0, 3: 29.0},  # a program running on the robot itself
}
"""Frames per second ``getImageRemote`` delivers per resolution over each kind of link."""


class _Subscription:
    def __init__(self, camera: int, resolution: int, color_space: int, fps: int) -> None:
        self.camera, self.resolution, self.color_space = camera, resolution, color_space
        self.fps = max(1.0, min(float(fps), CAMERA_MAX_FPS))
        self.next_at = 0.0


class VideoDevice(Service):
    _name = "ALVideoDevice"

    def __init__(self, pepper: SimulatedPepper) -> None:
        super().__init__(pepper)
        self._lock = threading.Lock()
        self._last_delivery = 0.0

    @qi.bind(qi.String, [qi.String, qi.Int32, qi.Int32, qi.Int32, qi.Int32])
    def subscribeCamera(self, name, cameraIndex, resolution, colorSpace, fps):
        self._record("subscribeCamera", name, cameraIndex, resolution, colorSpace, fps)
        if cameraIndex not in (K_TOP_CAMERA, K_BOTTOM_CAMERA):
            raise RuntimeError(f"ALVideoDevice.subscribeCamera: camera {cameraIndex} not simulated")
        if resolution not in RESOLUTIONS:
            raise RuntimeError(f"ALVideoDevice.subscribeCamera: unknown resolution {resolution}")
        if colorSpace not in (K_RGB_COLOR_SPACE, K_BGR_COLOR_SPACE):
            raise RuntimeError(f"ALVideoDevice.subscribeCamera: color space {colorSpace} not simulated")
        subscribers = self._pepper.camera_subscribers
        if not self._pepper.camera_available:
            self._pepper._refused(self._name, "subscribeCamera", (name,), "the camera is not available")
            return ""
        with self._lock:
            for handle in [name] + [f"{name}_{i}" for i in range(1, SUBSCRIPTIONS_PER_NAME)]:
                if handle not in subscribers:
                    subscribers[handle] = _Subscription(cameraIndex, resolution, colorSpace, fps)
                    return handle
        self._pepper._refused(self._name, "subscribeCamera", (name,), "six subscriptions of this name")
        return ""  # what NAOqi answers when it cannot subscribe

    @qi.bind(qi.List(qi.String), [])
    def getSubscribers(self):
        self._record("getSubscribers")
        with self._lock:
            return list(self._pepper.camera_subscribers)

    @qi.bind("(iiiiiiriffff)", [qi.String])
    def getImageRemote(self, handle):
        self._record("getImageRemote", handle)
        with self._lock:
            sub = self._pepper.camera_subscribers.get(handle)
            if sub is None:
                raise RuntimeError(f"ALVideoDevice.getImageRemote: no subscriber {handle!r}")
            # The link delivers at most link_rate frames a second, all subscribers together; a
            # client that asks again within that period waits for its turn.
            taken = max(time.monotonic(), sub.next_at)
            sub.next_at = taken + 1.0 / sub.fps
            delivered = max(taken + LINK_LATENCY_S, self._last_delivery + 1.0 / self._pepper.link_rate(sub.resolution))
            self._last_delivery = delivered
        stopping = self._pepper._stopping
        if stopping.wait(max(0.0, taken - time.monotonic())):
            raise RuntimeError("ALVideoDevice.getImageRemote: NAOqi is stopping")
        image, wall = self._pepper._camera_frame(sub.resolution), time.time()
        if sub.color_space == K_RGB_COLOR_SPACE:
            image = image[:, :, ::-1]
        data = np.ascontiguousarray(image).tobytes()
        if stopping.wait(max(0.0, delivered - time.monotonic())):
            raise RuntimeError("ALVideoDevice.getImageRemote: NAOqi is stopping")
        width, height = RESOLUTIONS[sub.resolution]
        return (width, height, 3, sub.color_space, int(wall), int((wall % 1) * 1e6), data, sub.camera,
                0.4969, -0.3863, -0.4969, 0.3863)

    @qi.bind(qi.Bool, [qi.String])
    def releaseImage(self, handle):
        self._record("releaseImage", handle)
        return True

    @qi.bind(qi.Bool, [qi.String])
    def unsubscribe(self, handle):
        self._record("unsubscribe", handle)
        with self._lock:
            return self._pepper.camera_subscribers.pop(handle, None) is not None
