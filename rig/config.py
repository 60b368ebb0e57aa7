"""The bench description `rig.toml`: devices, dialects, ports, limits and LED positions.

`load_config(path | None) -> BenchConfig` reads a file with tomllib (None = the embedded default
bench `rig/defaults/bench.toml`, which the simulator drives) and validates every value; a bad value
raises one `ConfigError` naming the file, the key, what was found and what is allowed.

``[probes] chrome_reflectance`` is the chrome ball's reflectance (one number or [R, G, B] in
(0, 1], default 1; see `ProbeConfig`). Units: degrees, seconds, metres. LED positions are in the world frame of DESIGN.md (+Y up, camera
on +Z looking toward -Z, object at the origin). Ports are a device path, any pyserial URL
(``socket://``, ``loop://``, ``spy://``), ``usb:VID:PID`` or ``usb:VID:PID:SERIAL`` (resolved with
`serial.tools.list_ports` by `resolve_port`), or ``sim`` (the simulated device).
"""

from __future__ import annotations

import math
import sys
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from rig.errors import ConfigError

DIALECTS = ("rig", "grbl")
_MISSING = object()


@dataclass(frozen=True)
class TurntableConfig:
    """The turntable: dialect, port, and motion limits (deg, deg/s, deg/s^2)."""

    dialect: str = "rig"
    port: str = "sim"
    baudrate: int = 115200
    timeout_s: float = 0.5
    retries: int = 3
    min_deg: float = -180.0
    max_deg: float = 180.0
    speed_deg_s: float = 90.0
    accel_deg_s2: float = 180.0
    home_deg: float = 0.0
    tolerance_deg: float = 0.01


@dataclass(frozen=True)
class LightStageConfig:
    """The LED light stage: port, channel count, watchdog (s), LED positions (m, world frame).

    ``positions_m`` holds one (x, y, z) per channel; ``rings`` the channel indices of each ring
    (for the ``ring:R`` pattern); ``patterns`` named channel groups from the file.
    """

    port: str = "sim"
    baudrate: int = 115200
    timeout_s: float = 0.25
    retries: int = 3
    watchdog_s: float = 2.0
    positions_m: tuple[tuple[float, float, float], ...] = ()
    rings: tuple[tuple[int, ...], ...] = ()
    patterns: Mapping[str, tuple[int, ...]] = field(default_factory=lambda: MappingProxyType({}))

    @property
    def channels(self) -> int:
        """Number of LED channels K."""
        return len(self.positions_m)

    @property
    def led_positions(self) -> np.ndarray:
        """(K, 3) float64 LED positions in metres, world frame (a fresh read-only array)."""
        out = np.array(self.positions_m, dtype=np.float64).reshape(-1, 3)
        out.setflags(write=False)
        return out

    @property
    def led_directions(self) -> np.ndarray:
        """(K, 3) unit directions from the origin (the object centre) toward each LED."""
        p = self.led_positions
        return p / np.linalg.norm(p, axis=1, keepdims=True)


@dataclass(frozen=True)
class ProbeConfig:
    """The light probes. ``chrome_reflectance`` (R, G, B): the chrome ball's mirror reflectance
    per channel, each in (0, 1], in the processed frames' colour space; the probe map is the
    ball's image divided by it. Default 1 (a perfect mirror): the simulated bench's ball
    (sim/defaults/scene.toml ``reflectance = 1.0``), so the default bench needs no setting and
    older sessions calibrate as before. A real chrome ball reflects 60-90%, unequally per
    channel: measure it (the ball's image of a lamp against the lamp seen directly) and set it."""

    chrome_reflectance: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class BenchConfig:
    """The whole bench. ``camera`` is the raw ``[camera]`` table (read by the camera drivers);
    ``defaulted``: sections the file does not have, taken from the default (simulated) bench."""

    turntable: TurntableConfig
    lightstage: LightStageConfig
    probes: ProbeConfig = field(default_factory=ProbeConfig)
    camera: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    source: str = "<default bench>"
    defaulted: tuple[str, ...] = ()


def ring_positions(
    elevation_deg: float,
    count: int,
    azimuth_start_deg: float,
    azimuth_stop_deg: float,
    radius_m: float,
) -> np.ndarray:
    """(count, 3) positions (m) of a ring of LEDs on a dome, azimuths evenly from start to stop.

    Azimuth is measured from +Z toward +X (0 = toward the camera), elevation from the XZ plane
    toward +Y: p = r (cos(el) sin(az), sin(el), cos(el) cos(az)).
    """
    az = np.radians(np.linspace(azimuth_start_deg, azimuth_stop_deg, count))
    el = math.radians(elevation_deg)
    return radius_m * np.stack(
        [math.cos(el) * np.sin(az), np.full(count, math.sin(el)), math.cos(el) * np.cos(az)],
        axis=1,
    )


class _Table:
    """One TOML table being validated; every read names ``where.key`` in its error."""

    def __init__(self, data: Any, where: str, source: str) -> None:
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: [{where}] must be a table, found {data!r}")
        self.data = dict(data)
        self.where = where
        self.source = source
        self.used: set[str] = set()

    def fail(self, key: str, message: str) -> ConfigError:
        return ConfigError(f"{self.source}: {self.where}.{key} {message}")

    def get(self, key: str, kind: type | tuple[type, ...], default: Any = _MISSING) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is _MISSING:
                raise ConfigError(f"{self.source}: [{self.where}] is missing the key {key!r}")
            return default
        value = self.data[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        if float in kinds and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(value, bool) and bool not in kinds:
            raise self.fail(key, f"must be {_kind_names(kinds)}, found {value!r}")
        if not isinstance(value, kinds):
            raise self.fail(key, f"must be {_kind_names(kinds)}, found {value!r}")
        return value

    def number(
        self,
        key: str,
        default: float,
        *,
        low: float | None = None,
        high: float | None = None,
        positive: bool = False,
    ) -> float:
        value = self.get(key, float, default)
        if not math.isfinite(value):
            raise self.fail(key, f"must be a finite number, found {value!r}")
        if positive and value <= 0:
            raise self.fail(key, f"must be > 0, found {value!r}")
        if (low is not None and value < low) or (high is not None and value > high):
            raise self.fail(key, f"= {value!r} is outside [{low}, {high}]")
        return value

    def integer(self, key: str, default: int, *, low: int, high: int) -> int:
        value = self.get(key, int, default)
        if not low <= value <= high:
            raise self.fail(key, f"= {value!r} is outside [{low}, {high}]")
        return value

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise ConfigError(
                f"{self.source}: [{self.where}] has unknown key(s) {', '.join(unknown)}; "
                f"allowed: {', '.join(sorted(self.used))}"
            )


def _kind_names(kinds: tuple[type, ...]) -> str:
    names = {int: "an integer", float: "a number", str: "a string", bool: "true/false"}
    names |= {list: "an array", dict: "a table"}
    return " or ".join(names.get(k, k.__name__) for k in kinds)


def _port(table: _Table) -> str:
    port = table.get("port", str, "sim").strip()
    if not port:
        raise table.fail("port", "is empty; use a device path, a pyserial URL, usb:VID:PID or sim")
    if port.startswith("usb:"):
        _parse_usb(port, lambda msg: table.fail("port", msg))
    return port


def _parse_usb(spec: str, fail: Any) -> tuple[int, int, str | None]:
    parts = spec.split(":")
    if len(parts) not in (3, 4):
        raise fail(f"= {spec!r} is not usb:VID:PID or usb:VID:PID:SERIAL (hex VID, PID)")
    try:
        vid, pid = int(parts[1], 16), int(parts[2], 16)
    except ValueError:
        raise fail(f"= {spec!r}: VID and PID must be hexadecimal, e.g. usb:2341:0043") from None
    if not (0 <= vid <= 0xFFFF and 0 <= pid <= 0xFFFF):
        raise fail(f"= {spec!r}: VID and PID must be 16-bit (0000-FFFF)")
    return vid, pid, parts[3] if len(parts) == 4 else None


def _turntable(data: Any, source: str) -> TurntableConfig:
    t = _Table(data, "turntable", source)
    d = TurntableConfig()
    dialect = t.get("dialect", str, d.dialect)
    if dialect not in DIALECTS:
        raise t.fail("dialect", f"= {dialect!r} is unknown; valid: {', '.join(DIALECTS)}")
    cfg = TurntableConfig(
        dialect=dialect,
        port=_port(t),
        baudrate=t.integer("baudrate", d.baudrate, low=300, high=4_000_000),
        timeout_s=t.number("timeout_s", d.timeout_s, positive=True),
        retries=t.integer("retries", d.retries, low=0, high=100),
        min_deg=t.number("min_deg", d.min_deg, low=-3600, high=3600),
        max_deg=t.number("max_deg", d.max_deg, low=-3600, high=3600),
        speed_deg_s=t.number("speed_deg_s", d.speed_deg_s, positive=True),
        accel_deg_s2=t.number("accel_deg_s2", d.accel_deg_s2, positive=True),
        home_deg=t.number("home_deg", d.home_deg, low=-3600, high=3600),
        tolerance_deg=t.number("tolerance_deg", d.tolerance_deg, positive=True),
    )
    t.finish()
    if cfg.min_deg >= cfg.max_deg:
        raise ConfigError(
            f"{source}: turntable.min_deg = {cfg.min_deg} must be below max_deg = {cfg.max_deg}"
        )
    if not cfg.min_deg <= cfg.home_deg <= cfg.max_deg:
        raise ConfigError(
            f"{source}: turntable.home_deg = {cfg.home_deg} is outside the limits "
            f"[{cfg.min_deg}, {cfg.max_deg}] deg"
        )
    return cfg


def _lightstage(data: Any, source: str) -> LightStageConfig:
    t = _Table(data, "lightstage", source)
    d = LightStageConfig()
    port = _port(t)
    baudrate = t.integer("baudrate", d.baudrate, low=300, high=4_000_000)
    timeout_s = t.number("timeout_s", d.timeout_s, positive=True)
    retries = t.integer("retries", d.retries, low=0, high=100)
    watchdog_s = t.number("watchdog_s", d.watchdog_s, positive=True)
    radius = t.number("dome_radius_m", 1.0, positive=True)
    explicit = t.get("positions_m", list, None)
    ring_tables = t.get("ring", list, None)
    declared = t.get("channels", int, None)
    pattern_table = t.get("patterns", dict, {})
    t.finish()

    positions: list[np.ndarray] = []
    rings: list[tuple[int, ...]] = []
    if explicit is not None:
        try:
            arr = np.array(explicit, dtype=np.float64)
        except (TypeError, ValueError):
            raise t.fail("positions_m", "must be an array of [x, y, z] numbers (m)") from None
        if arr.ndim != 2 or arr.shape[1] != 3 or not np.all(np.isfinite(arr)):
            raise t.fail("positions_m", f"must be K x 3 finite numbers (m), found {arr.shape}")
        positions.append(arr)
    for i, ring_data in enumerate(ring_tables or []):
        r = _Table(ring_data, f"lightstage.ring[{i}]", source)
        count = r.integer("count", 8, low=1, high=1024)
        ring = ring_positions(
            r.number("elevation_deg", 0.0, low=-90, high=90),
            count,
            r.number("azimuth_start_deg", -90.0, low=-360, high=360),
            r.number("azimuth_stop_deg", 90.0, low=-360, high=360),
            r.number("radius_m", radius, positive=True),
        )
        r.finish()
        start = sum(len(p) for p in positions)
        rings.append(tuple(range(start, start + count)))
        positions.append(ring)
    if watchdog_s < 4 * timeout_s:
        raise ConfigError(
            f"{source}: lightstage.watchdog_s = {watchdog_s:g} must be at least 4 x timeout_s "
            f"= {4 * timeout_s:g} s, or a few lost lines would turn the LEDs off"
        )
    if not positions:
        raise ConfigError(f"{source}: [lightstage] needs positions_m or [[lightstage.ring]] tables")
    allp = np.concatenate(positions, axis=0)
    k = len(allp)
    if declared is not None and declared != k:
        raise t.fail("channels", f"= {declared} but the LED positions describe {k} LEDs")
    if np.any(np.linalg.norm(allp, axis=1) == 0):
        raise t.fail("positions_m", "has an LED at the origin (where the object is)")

    patterns: dict[str, tuple[int, ...]] = {}
    for name, members in pattern_table.items():
        if ":" in name or name in ("all", "off"):
            raise ConfigError(
                f"{source}: lightstage.patterns.{name} clashes with a built-in pattern name "
                "(all, off, led:K, leds:A,B, ring:R)"
            )
        ok = isinstance(members, list) and all(
            isinstance(m, int) and not isinstance(m, bool) for m in members
        )
        if not ok or not all(0 <= m < k for m in members):
            raise ConfigError(
                f"{source}: lightstage.patterns.{name} must be a list of channel indices "
                f"0..{k - 1}, found {members!r}"
            )
        patterns[name] = tuple(members)
    return LightStageConfig(
        port=port,
        baudrate=baudrate,
        timeout_s=timeout_s,
        retries=retries,
        watchdog_s=watchdog_s,
        positions_m=tuple(tuple(float(c) for c in p) for p in allp),
        rings=tuple(rings),
        patterns=MappingProxyType(patterns),
    )


def _probes(data: Any, source: str) -> ProbeConfig:
    t = _Table(data, "probes", source)
    value = t.get("chrome_reflectance", (float, list), 1.0)
    t.finish()
    values = value if isinstance(value, list) else [value]
    ok = len(values) in (1, 3) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and 0.0 < v <= 1.0 for v in values
    )
    if not ok:
        raise t.fail(
            "chrome_reflectance",
            f"= {value!r} is not allowed; expected one number or [R, G, B], each in (0, 1] "
            "(a fraction of the light the ball reflects; a real chrome ball 0.6-0.9)",
        )
    rgb = tuple(float(v) for v in (values * 3 if len(values) == 1 else values))
    return ProbeConfig(chrome_reflectance=rgb)  # type: ignore[arg-type]


def parse_config(data: Mapping[str, Any], source: str = "<config>") -> BenchConfig:
    """Validate a parsed TOML document into a `BenchConfig` (raises `ConfigError`)."""
    allowed = {"turntable", "lightstage", "camera", "probes"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(
            f"{source}: unknown section(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}"
        )
    camera = data.get("camera", {})
    if not isinstance(camera, dict):
        raise ConfigError(f"{source}: [camera] must be a table, found {camera!r}")
    return BenchConfig(
        turntable=_turntable(data.get("turntable", {}), source),
        lightstage=_lightstage(data.get("lightstage", _default_table("lightstage")), source),
        probes=_probes(data.get("probes", {}), source),
        camera=MappingProxyType(dict(camera)),
        source=source,
        defaulted=("lightstage",) if "lightstage" not in data else (),
    )


def _default_table(section: str) -> dict[str, Any]:
    return tomllib.loads(_default_text())[section]


def _default_text() -> str:
    return resources.files("rig").joinpath("defaults/bench.toml").read_text(encoding="utf-8")


def load_config(path: str | Path | None = None) -> BenchConfig:
    """Read and validate a ``rig.toml``; None gives the embedded default (simulated) bench."""
    if path is None:
        return parse_config(tomllib.loads(_default_text()), "<default bench>")
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such configuration file") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    return parse_config(data, str(p))


def extra_hint(extra: str, package: str) -> str:
    """How to install an optional extra of this distribution. rig is installed from its
    checkout (a different, unrelated ``rig`` is on PyPI), so the advice names the checkout's
    extra and the package itself."""
    return (
        f"pip install -e '.[{extra}]' in the rig checkout (or pip install {package}); not "
        f"pip install 'rig[{extra}]': the 'rig' on PyPI is another project"
    )


#: bytes of one raw frame when rig.toml gives no ``[camera] frame_bytes`` (a 24 MP raw file)
ASSUMED_RAW_BYTES = 30_000_000


def raw_frame_bytes(config: BenchConfig, sim_bytes: int | None = None) -> tuple[int, str]:
    """The size of one raw frame for disk estimates, and where it comes from: on the simulated
    bench (``sim_bytes`` given) the simulated camera's DNG, which is what it writes; else
    rig.toml's ``[camera] frame_bytes``; else `ASSUMED_RAW_BYTES`. The one figure `rig doctor`
    and `rig capture --dry-run` both use."""
    value = config.camera.get("frame_bytes")
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value <= 0):
        raise ConfigError(
            f"{config.source}: camera.frame_bytes = {value!r} must be a positive integer "
            "(bytes of one raw frame)"
        )
    if sim_bytes:
        return int(sim_bytes), "the simulated camera's DNG"
    if value is not None:
        return int(value), f"[camera] frame_bytes of {config.source}"
    return ASSUMED_RAW_BYTES, (
        f"{ASSUMED_RAW_BYTES / 1e6:.0f} MB assumed: set [camera] frame_bytes in rig.toml"
    )


#: the files every command reads from the current folder when present (`find_bench_files`)
BENCH_FILE = "rig.toml"
PLAN_FILE = "plan.toml"


@dataclass(frozen=True)
class BenchFiles:
    """Which bench and plan a command uses: ``config`` the rig.toml (None: the built-in
    simulated bench), ``plan`` the plan TOML (None: the built-in plan), ``sim`` whether the bench
    is simulated, ``notes`` what was chosen and why, in words (for stderr)."""

    config: Path | None
    plan: Path | None
    sim: bool
    notes: tuple[str, ...] = ()


def find_bench_files(
    config: str | Path | None = None,
    plan: str | Path | None = None,
    *,
    sim: bool = False,
    cwd: str | Path | None = None,
    plan_used: bool = True,
) -> BenchFiles:
    """The bench and plan of a command: ``--config`` / ``--plan`` when given, else
    ``./rig.toml`` and ``./plan.toml`` of ``cwd`` (default the current folder) when present,
    saying so (nothing is said otherwise: an error about the default bench's 'sim' ports says
    what to do), else the built-in simulated bench and the built-in plan. ``sim`` (``--sim``)
    simulates the chosen bench; with no rig.toml the bench is the simulated one anyway.
    ``plan_used=False``: the command takes no plan (no plan note)."""
    here = Path(cwd) if cwd is not None else Path.cwd()
    notes: list[str] = []
    config_path = Path(config) if config is not None else None
    if config_path is None and (here / BENCH_FILE).is_file():
        config_path = here / BENCH_FILE if cwd is not None else Path(BENCH_FILE)
        notes.append(
            f"using ./{BENCH_FILE} found in this folder"
            + (" (simulated: --sim)" if sim else "")
            + "; --config FILE chooses another"
        )
    plan_path = Path(plan) if plan is not None else None
    if plan_used and plan_path is None and (here / PLAN_FILE).is_file():
        plan_path = here / PLAN_FILE if cwd is not None else Path(PLAN_FILE)
        notes.append(f"using ./{PLAN_FILE} found in this folder; --plan FILE chooses another")
    return BenchFiles(config_path, plan_path, sim or config_path is None, tuple(notes))


def use_bench_files(args: Any, say: Any = None) -> BenchFiles:
    """Apply `find_bench_files` to a parsed command line: ``args.config`` (and ``args.plan`` when
    the command takes a plan) become the files found (a found file as a ``str``, as if typed;
    given ones stay as parsed); each note is passed to ``say`` (default: printed on stderr as
    ``rig: ...``). Done once per namespace: a second call returns the first answer."""
    done = getattr(args, "_bench_files", None)
    if done is not None:
        return done
    has_plan = hasattr(args, "plan")
    files = find_bench_files(getattr(args, "config", None), getattr(args, "plan", None),
                             sim=bool(getattr(args, "sim", False)), plan_used=has_plan)  # fmt: skip

    def chosen(found: Path | None, given: Any) -> Any:
        return given if found is None or given is not None else str(found)

    if hasattr(args, "config"):
        args.config = chosen(files.config, args.config)
    if has_plan:
        args.plan = chosen(files.plan, args.plan)
    args._bench_files = files
    for note in files.notes:
        if say is None:
            print(f"rig: {note}", file=sys.stderr)
        else:
            say(note)
    return files


def resolve_port(spec: str, device: str = "device") -> str:
    """A port spec -> something `serial.serial_for_url` opens.

    ``usb:VID:PID[:SERIAL]`` is looked up among the connected ports
    (`serial.tools.list_ports.comports`); exactly one must match. Anything else is returned as is.
    """
    if not spec.startswith("usb:"):
        return spec
    from serial.tools import list_ports

    vid, pid, serial_number = _parse_usb(spec, lambda msg: ConfigError(f"{device}: port {msg}"))
    found = [
        p
        for p in list_ports.comports()
        if p.vid == vid
        and p.pid == pid
        and (serial_number is None or p.serial_number == serial_number)
    ]
    if len(found) == 1:
        return found[0].device
    if not found:
        raise ConfigError(
            f"{device}: no connected port matches {spec} (connected: "
            f"{', '.join(_describe_port(p) for p in list_ports.comports()) or 'none'})"
        )
    raise ConfigError(
        f"{device}: {len(found)} ports match {spec} ({', '.join(p.device for p in found)}); "
        "add the serial number: usb:VID:PID:SERIAL"
    )


def _describe_port(p: Any) -> str:
    if p.vid is None:
        return p.device
    return f"{p.device} (usb:{p.vid:04X}:{p.pid:04X}:{p.serial_number or '-'})"


__all__ = [
    "ASSUMED_RAW_BYTES",
    "BENCH_FILE",
    "DIALECTS",
    "PLAN_FILE",
    "BenchConfig",
    "BenchFiles",
    "LightStageConfig",
    "ProbeConfig",
    "TurntableConfig",
    "extra_hint",
    "find_bench_files",
    "load_config",
    "parse_config",
    "raw_frame_bytes",
    "resolve_port",
    "ring_positions",
    "use_bench_files",
]
