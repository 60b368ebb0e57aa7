"""Camera drivers: gphoto2 (against a fake gphoto2 module), OpenCV video, hot folder."""

import types
from collections import deque
from pathlib import Path

import cv2
import numpy as np
import pytest

from capture import Bench, open_capture_session, plan_from_toml, read_raw, run_plan
from rig.devices.cameras import GPhoto2Camera, HotFolderCamera, VideoCamera, open_camera
from rig.devices.cameras.gphoto import parse_shutter
from rig.devices.roles import Camera
from rig.errors import ConfigError, DeviceError, DeviceTimeout
from sim.dng import dng_bytes

SHUTTERS = ["bulb", "30", "2", "1", "0.5", "1/4", "1/60", "1/250", "1/320", "1/1000", "1/4000"]
TIMEOUT, FILE_ADDED = 0, 2


def _raw_bytes(value=2000):
    return dng_bytes(
        np.full((32, 48), value, np.uint16),
        black_level=512,
        white_level=16383,
        color_matrix=np.eye(3),
        as_shot_neutral=np.ones(3),
        exposure_s=0.004,
    )


class GPError(Exception):
    def __init__(self, code):
        super().__init__(f"[{code}] Unspecified error")
        self.code = code


class Widget:
    def __init__(self, value, choices=()):
        self.value, self.choices = value, list(choices)

    def get_value(self):
        return self.value

    def set_value(self, value):
        if self.choices and value not in self.choices:
            raise GPError(-2)
        self.value = value

    def get_choices(self):
        return iter(self.choices)


class FakeGPCamera:
    """Enough of gphoto2.Camera: config widgets, events, capture, a card of files."""

    def __init__(self, *, busy=0, raw_name="IMG_0001.DNG", jpeg_first=True, stale=True):
        self.config = {
            "shutterspeed": Widget("1/60", SHUTTERS),
            "iso": Widget("400", ["100", "400"]),
        }
        self.busy, self.raw_name, self.jpeg_first = busy, raw_name, jpeg_first
        self.events = deque()
        self.card = {}
        self.log = []
        if stale:  # a file from before that nobody fetched
            self.card["/store/OLD.JPG"] = b"old"
            self.events.append((FILE_ADDED, types.SimpleNamespace(folder="/store", name="OLD.JPG")))

    def wait_for_event(self, timeout_ms):
        return self.events.popleft() if self.events else (TIMEOUT, None)

    def get_single_config(self, name):
        w = self.config[name]
        return Widget(w.value, w.choices)

    def set_single_config(self, name, widget):
        self.log.append(("set", name, widget.value))
        self.config[name].value = widget.value

    def capture(self, kind):
        if self.busy:
            self.busy -= 1
            raise GPError(-110)
        self.log.append(("capture", self.config["shutterspeed"].value))
        names = (
            ["IMG_0001.JPG", self.raw_name] if self.jpeg_first else [self.raw_name, "IMG_0001.JPG"]
        )
        names = [n for n in names if n]
        for n in names:
            self.card[f"/store/{n}"] = _raw_bytes() if n == self.raw_name else b"jpeg"
        for n in names[1:]:
            self.events.append((FILE_ADDED, types.SimpleNamespace(folder="/store", name=n)))
        return types.SimpleNamespace(folder="/store", name=names[0])

    def file_get(self, folder, name, kind):
        data = self.card[f"{folder}/{name}"]
        self.log.append(("get", name))
        return types.SimpleNamespace(save=lambda path: Path(path).write_bytes(data))

    def file_delete(self, folder, name):
        self.log.append(("delete", name))
        del self.card[f"{folder}/{name}"]

    def exit(self):
        self.log.append(("exit",))


GP = types.SimpleNamespace(
    GPhoto2Error=GPError,
    GP_EVENT_TIMEOUT=TIMEOUT,
    GP_EVENT_FILE_ADDED=FILE_ADDED,
    GP_CAPTURE_IMAGE=0,
    GP_FILE_TYPE_NORMAL=1,
)


def _gphoto(cam, **kw):
    sleeps = []
    clock = iter(np.arange(0, 1000, 0.5))
    return GPhoto2Camera(GP, cam, sleep=sleeps.append, clock=lambda: next(clock), **kw), sleeps


def test_parse_shutter():
    assert parse_shutter("1/250") == 0.004 and parse_shutter("2.5s") == 2.5
    assert parse_shutter("30") == 30.0 and parse_shutter("bulb") is None


def test_gphoto2_capture_with_busy_retries_event_draining_and_raw_download(tmp_path):
    cam = FakeGPCamera(busy=2)
    g, sleeps = _gphoto(cam, settings={"iso": "100"})
    assert isinstance(g, Camera)
    exp = g.expose(0.003, tmp_path / "frame.raw")
    assert exp.path == tmp_path / "frame.dng" and exp.path.read_bytes() == _raw_bytes()
    assert exp.exposure_s == 1 / 320 and exp.metadata["shutterspeed"] == "1/320"
    assert sleeps == [0.2, 0.4]  # two busy replies, exponential backoff
    assert cam.card == {}  # the stale file and both captured files are off the card
    assert cam.log[:4] == [
        ("set", "iso", "100"),
        ("delete", "OLD.JPG"),  # drained and discarded before capturing
        ("set", "shutterspeed", "1/320"),
        ("capture", "1/320"),
    ]
    assert ("get", "IMG_0001.DNG") in cam.log and ("get", "IMG_0001.JPG") not in cam.log
    assert read_raw(exp.path).rgb.shape == (32, 48, 3)
    g.close()
    assert cam.config["shutterspeed"].value == "1/60" and cam.config["iso"].value == "400"
    assert cam.log[-1] == ("exit",)


def test_gphoto2_raw_first_order_and_exact_choice(tmp_path):
    cam = FakeGPCamera(jpeg_first=False, stale=False)
    g, _ = _gphoto(cam)
    exp = g.expose(0.004, tmp_path / "f.raw")
    assert exp.exposure_s == 0.004 and exp.path.suffix == ".dng" and cam.card == {}


def test_gphoto2_errors(tmp_path):
    g, sleeps = _gphoto(FakeGPCamera(busy=99), retries=3)
    with pytest.raises(DeviceError, match=r"gphoto2 error -110"):
        g.expose(0.01, tmp_path / "f.raw")
    assert len(sleeps) == 3
    g, _ = _gphoto(FakeGPCamera())
    with pytest.raises(DeviceError, match=r"outside the camera's shutter range \[0.00025, 30\] s"):
        g.expose(100.0, tmp_path / "f.raw")
    g, _ = _gphoto(FakeGPCamera(raw_name=None), files_timeout_s=2.0)
    with pytest.raises(DeviceTimeout, match=r"no raw file within 2 s.*imageformat to RAW"):
        g.expose(0.01, tmp_path / "f.raw")


def test_gphoto2_camera_in_a_capture(tmp_path):
    plan = plan_from_toml('[[block]]\nname = "b"\nlights = ["off"]\nexposures_s = [0.004, 0.016]\n')
    g, _ = _gphoto(FakeGPCamera(busy=1))
    with open_capture_session(tmp_path, "s", plan, channels=0) as s:
        report = run_plan(plan, s, Bench(camera=g), progress=False)
        assert report.complete and s.verify().ok
        assert sorted(f.file for f in s.frame_records()) == [
            "frames/b-a0-off-e0.dng",
            "frames/b-a0-off-e1.dng",
        ]
        assert s.frames["b-a0-off-e1"].record["camera"]["shutterspeed"] == "1/60"


class StaleCapture:
    """A VideoCapture stand-in with a 3-frame buffer: after a light change the next 3 frames
    still show the old light."""

    def __init__(self, lights):
        self.lights, self.buffer, self.current = lights, deque(), None

    def grab(self):
        self.buffer.append(self.lights["level"])
        self.current = self.buffer.popleft() if len(self.buffer) > 3 else -1
        return True

    def retrieve(self):
        return True, np.full((8, 8, 3), max(self.current, 0), np.uint8)

    def set(self, prop, value):
        return True

    def release(self):
        pass


def test_video_drops_stale_frames_after_a_light_change(tmp_path):
    lights = {"level": 10}
    stale = VideoCamera(StaleCapture(lights), drop_frames=0)
    for _ in range(4):
        stale.expose(0.01, tmp_path / "warm")  # fill the buffer at level 10
    lights["level"] = 200
    frame = cv2.imread(str(stale.expose(0.01, tmp_path / "a").path))
    assert frame[0, 0, 0] == 10  # without dropping: the old light
    lights["level"] = 10
    for _ in range(4):
        stale.expose(0.01, tmp_path / "warm")
    fresh = VideoCamera(StaleCapture(lights), drop_frames=3)
    fresh.expose(0.01, tmp_path / "warm")
    lights["level"] = 200
    frame = cv2.imread(str(fresh.expose(0.01, tmp_path / "b").path))
    assert frame[0, 0, 0] == 200


def test_video_file_through_opencv(tmp_path):
    for k in range(5):
        cv2.imwrite(str(tmp_path / f"f_{k:03d}.png"), np.full((16, 24, 3), 40 * k, np.uint8))
    cam = open_camera(f"video:{tmp_path}/f_%03d.png", {"drop_frames": 1})
    got = [cv2.imread(str(cam.expose(0.01, tmp_path / f"out{i}").path))[0, 0, 0] for i in range(2)]
    assert got == [40, 120]  # frames 1 and 3: one dropped before each
    with pytest.raises(DeviceTimeout, match="no frame after 5 frames"):
        cam.expose(0.01, tmp_path / "out2")
    cam.close()


class SlowWriter:
    """Another program writing a file in chunks, one chunk per poll; the clock advances 0.1 s."""

    def __init__(self, path, data, chunks):
        size = -(-len(data) // chunks) if chunks else 0
        self.path, self.t = path, 0.0
        self.chunks = deque(data[k : k + size] for k in range(0, len(data), size or 1) if size)

    def sleep(self, dt):
        self.t += 0.1
        if self.chunks:
            with open(self.path, "ab") as f:
                f.write(self.chunks.popleft())

    def clock(self):
        return self.t


def test_hot_folder_takes_only_new_complete_files(tmp_path):
    inbox = tmp_path / "in"
    inbox.mkdir()
    (inbox / "old.dng").write_bytes(b"was here before")
    data = _raw_bytes()
    writer = SlowWriter(inbox / "IMG_7.dng", data, chunks=6)
    cam = HotFolderCamera(inbox, stable_s=0.25, clock=writer.clock, sleep=writer.sleep)
    exp = cam.expose(0.01, tmp_path / "frame.dng")
    assert exp.path.read_bytes() == data  # complete, not a partial read
    assert exp.metadata == {"source": "IMG_7.dng"}
    assert sorted(p.name for p in inbox.iterdir()) == ["old.dng"]
    quiet = SlowWriter(inbox / "never.dng", b"", chunks=0)
    cam = HotFolderCamera(inbox, timeout_s=1.0, clock=quiet.clock, sleep=quiet.sleep)
    with pytest.raises(DeviceTimeout, match="no new complete file within 1 s"):
        cam.expose(0.01, tmp_path / "x.dng")


def test_open_camera_errors(tmp_path):
    with pytest.raises(ConfigError, match="camera 'webcam' is unknown; valid: gphoto2"):
        open_camera("webcam")
    with pytest.raises(ConfigError, match=r"unknown option\(s\) \['speed'\].*'stable_s'"):
        open_camera(f"hotfolder:{tmp_path}", {"speed": 3})
    with pytest.raises(ConfigError, match="no such folder"):
        open_camera(f"hotfolder:{tmp_path}/nope")
    with pytest.raises(ConfigError, match="no such file"):
        open_camera(f"video:{tmp_path}/nope.mp4")
