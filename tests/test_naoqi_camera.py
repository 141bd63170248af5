"""The camera over NAOqi against the strict simulated Pepper (both profiles): one subscription, always released.

A real ``ALVideoDevice`` keeps a subscription after its client has gone and gives at most six per
name; the simulated one does the same, and paces frames as its link would (Wi-Fi by default).
"""
from __future__ import annotations

import asyncio
from collections.abc import Iterator

import time

import numpy as np
import pytest

from adapters.frames import FrameFeed
from adapters.naoqi import NaoqiRobot
from adapters.naoqi_camera import (
    CAMERA_NAME,
    K_BGR_COLOR_SPACE,
    K_QQVGA,
    K_QVGA,
    K_RGB_COLOR_SPACE,
    K_TOP_CAMERA,
    K_VGA,
    decode_image,
    parse_resolution,
)
from adapters.robot import FRAME_HEIGHT, FRAME_WIDTH, RobotError
from sim.video_device import LINK_RATES, SUBSCRIPTIONS_PER_NAME
from sim.pepper import SimulatedPepper, fit_frame
from tests.test_pepper_naoqi import PROFILES, Runner


@pytest.fixture(params=PROFILES)
def pepper(request: pytest.FixtureRequest) -> Iterator[SimulatedPepper]:
    sim = SimulatedPepper(naoqi_version=request.param).start()
    yield sim
    sim.stop()


def connected(run: Runner, sim: SimulatedPepper, **options) -> NaoqiRobot:
    robot = NaoqiRobot(sim.login_url, attempts=3, backoff=0.05, **options)
    run(robot.connect())
    return robot


def test_the_top_camera_is_subscribed_once_at_kqvga_and_released_on_close(pepper, run):
    robot = connected(run, pepper)
    frames = [run(robot.get_frame()) for _ in range(3)]
    assert pepper.camera_subscribers.keys() == {CAMERA_NAME}
    run(robot.close())
    (sub,) = pepper.calls_to("ALVideoDevice", "subscribeCamera")
    assert sub.args[:4] == (CAMERA_NAME, K_TOP_CAMERA, K_QVGA, K_BGR_COLOR_SPACE)
    assert all(f.shape == (FRAME_HEIGHT, FRAME_WIDTH, 3) for f in frames)
    assert [c.args for c in pepper.calls_to("ALVideoDevice", "unsubscribe")] == [(CAMERA_NAME,)]
    assert pepper.camera_subscribers == {}


def test_concurrent_consumers_share_one_subscription(pepper, run):
    robot = connected(run, pepper)

    async def both() -> list[np.ndarray | None]:
        return await asyncio.gather(*(robot.get_frame() for _ in range(4)))
    assert len(run(both())) == 4
    run(robot.close())
    assert len(pepper.calls_to("ALVideoDevice", "subscribeCamera")) == 1
    assert len(pepper.calls_to("ALVideoDevice", "getImageRemote")) == 4 and pepper.camera_subscribers == {}


def test_a_feed_gives_the_pose_loop_and_the_live_view_the_same_frames(pepper, run):
    robot = connected(run, pepper)

    async def consume() -> tuple[list[int], int]:
        feed = FrameFeed(robot).start()
        seen, got = [], 0
        for _ in range(4):
            frame = await feed.next(got)
            got = frame.seq
            seen.append(got)
            assert feed.latest() is frame  # the live view draws exactly this one
        await feed.stop()
        return seen, feed.frames
    seen, pulled = run(consume())
    run(robot.close())
    asked = len(pepper.calls_to("ALVideoDevice", "getImageRemote"))
    assert seen == sorted(set(seen)) and pulled <= asked <= pulled + 1  # one may be under way at the stop
    assert len(pepper.calls_to("ALVideoDevice", "subscribeCamera")) == 1 and pepper.camera_subscribers == {}


def test_subscriptions_left_by_earlier_sessions_are_released_first(pepper, run):
    leaky = connected(run, pepper)
    for _ in range(3):  # three sessions that lost their link before unsubscribing
        run(leaky.link.call("ALVideoDevice", "subscribeCamera", CAMERA_NAME, 0, K_QVGA, K_BGR_COLOR_SPACE, 15))
    run(leaky.link.close())
    pepper.camera_subscribers["ALFaceDetection"] = object()  # someone else's: left alone
    assert len(pepper.camera_subscribers) == 4
    robot = connected(run, pepper)
    run(robot.get_frame())
    assert robot.camera.released_stale == [CAMERA_NAME, f"{CAMERA_NAME}_1", f"{CAMERA_NAME}_2"]
    assert set(pepper.camera_subscribers) == {CAMERA_NAME, "ALFaceDetection"}
    run(robot.close())
    assert set(pepper.camera_subscribers) == {"ALFaceDetection"}


def test_the_simulated_camera_gives_six_subscriptions_per_name_then_an_empty_handle(pepper, run):
    robot = connected(run, pepper)
    handles = [run(robot.link.call("ALVideoDevice", "subscribeCamera", "other", 0, K_QVGA, K_BGR_COLOR_SPACE, 5))
               for _ in range(SUBSCRIPTIONS_PER_NAME + 1)]
    run(robot.close())
    assert handles == ["other"] + [f"other_{i}" for i in range(1, SUBSCRIPTIONS_PER_NAME)] + [""]


def test_an_empty_handle_is_an_error_that_says_what_to_do(pepper, run):
    pepper.camera_available = False
    robot = connected(run, pepper)
    with pytest.raises(RobotError, match="gave no handle.*restart NAOqi"):
        run(robot.get_frame())
    run(robot.close())
    assert pepper.calls_to("ALVideoDevice", "getImageRemote") == []


def test_after_a_wifi_drop_the_stale_subscription_is_released_and_one_remains(pepper, run):
    robot = connected(run, pepper)
    run(robot.get_frame())
    assert pepper.drop_links() >= 1  # the robot keeps running, and keeps the subscription
    assert run(robot.get_frame()).shape == (FRAME_HEIGHT, FRAME_WIDTH, 3)
    # subscribed again under the same name: the stale one was released first (else "pepper_coach_1")
    assert len(pepper.calls_to("ALVideoDevice", "subscribeCamera")) == 2
    assert list(pepper.camera_subscribers) == [CAMERA_NAME]
    run(robot.close())
    assert pepper.camera_subscribers == {}


def test_a_wifi_drop_while_subscribing_leaves_one_subscription(pepper, run):
    """The robot makes the subscription, its answer is lost with the link: subscribing again must not
    leave the first one behind (NAOqi keeps it, and six of them block the camera)."""
    robot = connected(run, pepper)
    drops: list[int] = []

    def drop_during_the_first_subscribe(call) -> None:
        if call.method == "subscribeCamera" and not drops:
            drops.append(pepper.drop_links())
    pepper.on_call = drop_during_the_first_subscribe
    assert run(robot.get_frame()).shape == (FRAME_HEIGHT, FRAME_WIDTH, 3)
    assert drops and drops[0] >= 1
    assert len(pepper.calls_to("ALVideoDevice", "subscribeCamera")) == 2
    assert list(pepper.camera_subscribers) == [robot.camera.handle]
    run(robot.close())
    assert pepper.camera_subscribers == {}


@pytest.mark.parametrize("rates, chosen", [
    ({0: 30.0, 1: 20.0, 2: 5.0, 3: 1.0}, K_QVGA),
    (LINK_RATES["gigabit"], K_VGA),
    ({0: 6.0, 1: 4.0, 2: 2.0, 3: 1.0}, K_QQVGA),  # none gives 10 fps: the fastest
])
def test_auto_takes_the_largest_resolution_that_gives_ten_fps(run, rates, chosen):
    with SimulatedPepper(link=rates) as sim:
        robot = connected(run, sim, camera_resolution=None)
        run(robot.get_frame())
        run(robot.close())
    assert robot.camera.resolution == chosen
    measured = [m.resolution for m in robot.camera.measurements]
    assert measured == [r for r in (K_VGA, K_QVGA, K_QQVGA) if r >= chosen]
    assert sim.camera_subscribers == {}


@pytest.mark.parametrize("after_s", [0.0, 0.01, 0.05, 0.5, 1.2])
def test_a_frame_cancelled_at_any_point_leaves_no_subscription_after_close(pepper, run, after_s):
    robot = connected(run, pepper, camera_resolution=None)  # auto: probes, several subscriptions

    async def cancel_midway() -> None:
        task = asyncio.ensure_future(robot.get_frame())
        await asyncio.sleep(after_s)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    run(cancel_midway())
    run(robot.close())
    assert pepper.camera_subscribers == {}


@pytest.mark.parametrize("resolution", [K_QQVGA, K_QVGA, K_VGA])
def test_the_simulated_wifi_never_delivers_faster_than_softbanks_table(run, resolution):
    with SimulatedPepper() as sim:
        robot = connected(run, sim)
        measured = run(robot.camera.measure(resolution, 1.2))
        run(robot.close())
    cap = min(LINK_RATES["wifi"][resolution], 15.0)  # the robot asks for 15 fps
    assert 0 < measured.fps <= cap * 1.05, (measured, cap)


def test_frame_content_survives_the_trip_through_the_camera(run):
    rng = np.random.default_rng(0)
    source = np.kron(rng.integers(0, 256, size=(8, 12, 3), dtype=np.uint8), np.ones((40, 40, 1), np.uint8))
    with SimulatedPepper(frame_source=lambda: source) as sim:
        robot = connected(run, sim, camera_resolution=K_VGA)
        frame = run(robot.get_frame())
        run(robot.close())
    error = np.abs(frame.astype(int) - source.astype(int))
    assert np.median(error) <= 2 and error.mean() < 12


def test_rgb_image_is_decoded_to_bgr_and_bad_sizes_are_refused():
    rgb = np.zeros((2, 3, 3), dtype=np.uint8)
    rgb[..., 0] = 255  # red in RGB
    bgr = decode_image([3, 2, 3, K_RGB_COLOR_SPACE, 0, 0, rgb.tobytes(), 0])
    assert bgr[0, 0].tolist() == [0, 0, 255]
    assert decode_image(None) is None
    with pytest.raises(Exception, match="bytes"):
        decode_image([3, 2, 3, K_BGR_COLOR_SPACE, 0, 0, b"\x00" * 5, 0])


def test_paper_frame_crop_keeps_the_centre():
    vga = np.zeros((480, 640, 3), dtype=np.uint8)
    vga[240, 320] = 255
    out = fit_frame(vga, crop=True)  # the robot's camera image made the coach's frame
    assert out.shape == (320, 480, 3)
    y, x = np.unravel_index(out[..., 0].argmax(), out.shape[:2])
    assert abs(y - 160) <= 1 and abs(x - 240) <= 1
    assert fit_frame(out, 640, 480).shape == (480, 640, 3)


@pytest.mark.parametrize("text, expected", [("auto", None), ("QVGA", K_QVGA), (" vga ", K_VGA)])
def test_camera_resolution_names(text, expected):
    assert parse_resolution(text) == expected


def test_an_unknown_camera_resolution_names_the_choices():
    with pytest.raises(ValueError, match="auto or one of qqvga, qvga, vga, 4vga"):
        parse_resolution("hd")


def test_frames_are_stamped_with_the_robots_image_time_on_the_local_clock(pepper, run):
    """The pose stamps must follow when the camera took each image, not when it was asked for or
    arrived: the link's queueing would otherwise show up as the person's tempo."""
    robot = connected(run, pepper)

    async def pull() -> list[tuple[float, float, float | None]]:
        feed = FrameFeed(robot).start()
        out, got = [], 0
        for _ in range(6):
            frame = await feed.next(got)
            got = frame.seq
            out.append((frame.taken, time.monotonic(), robot.frame_time()))
        await feed.stop()
        return out
    frames = run(pull())
    run(robot.close())
    robot_times = np.array([r for _, _, r in frames])
    taken = np.array([t for t, _, _ in frames])
    arrived = np.array([a for _, a, _ in frames])
    assert np.all(np.isfinite(robot_times))  # the simulated ALVideoDevice stamps its images
    # each stamp is the robot's time plus the clock offset, which only ever shrinks (it is the least
    # delay seen so far), and no stamp is later than its frame reached us
    offsets = taken - robot_times
    assert np.all(np.diff(offsets) <= 1e-9)
    assert np.all(taken <= arrived + 1e-9)
