"""Capture plans: TOML in, a generator of small frozen steps out (plans are data).

A plan is a list of blocks run in order. A ``stills`` block is the product
``board views x turntable angles x light patterns x exposure bracket``; a ``video`` block takes
``frames`` frames at ``rate_hz`` while the turntable sweeps and/or the light patterns cycle.

```toml
name = "example"
settle_s = 0.0                 # wait after a light change before exposing (s)

[[block]]
name = "camera"                # step-id prefix: [a-z0-9_]+, unique in the plan
kind = "stills"                # "stills" (default) or "video"
board_views = [0, 1, 2]        # optional: the operator shows ChArUco board view k (then hides it)
angles_deg = [0.0]             # turntable angles (deg); default [0]
lights = ["all"]               # "led:3", "leds:0,1,2", "all", "off", "each", "environment"
exposures_s = [0.01, 0.04]     # the bracket (s), merged to one HDR image per group

[[block]]
name = "spin"
kind = "video"
rate_hz = 10.0
frames = 36
exposure_s = 0.01
turntable_deg = [0.0, 350.0]   # linear sweep over the frames (optional)
lights = ["led:0", "led:1"]    # cycled, each held for frames / len(lights) frames
```

Light patterns: ``led:K`` one LED (0-based), ``leds:I,J,...`` a group, ``all`` every LED,
``off`` none, ``each`` expands to ``led:0 .. led:K-1`` (K = the light stage's channels), and
``environment`` all LEDs off with the environment lighting on (asked of the operator).

Steps (frozen): :class:`Move`, :class:`SetLights`, :class:`Request` (to the operator) and
:class:`Expose`. An Expose carries its stable ``step_id`` (the frame name), its ``group`` (the
bracket it belongs to: one HDR image per group) and the bench state it expects. Step ids look like
``camera-v03-a0-all-e1``, ``lights-a90-led07-e0``, ``spin-f0012``.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from rig.errors import ConfigError, LimitError

BLOCK_KINDS = ("stills", "video")
_NAME_RE = re.compile(r"^[a-z0-9_]+$")
_STILLS_KEYS = {"name", "kind", "board_views", "angles_deg", "lights", "exposures_s", "gain"}
_VIDEO_KEYS = {"name", "kind", "rate_hz", "frames", "exposure_s", "turntable_deg", "lights", "gain"}
_TOP_KEYS = {"name", "description", "settle_s", "block"}


# ----------------------------------------------------------------------------------- steps
@dataclass(frozen=True)
class Move:
    """Turn the turntable to an absolute angle (deg)."""

    angle_deg: float


@dataclass(frozen=True)
class SetLights:
    """Set every light-stage channel: ``levels`` has one intensity in [0, 1] per channel."""

    pattern: str
    levels: tuple[float, ...]


@dataclass(frozen=True)
class Request:
    """Ask the operator (rig.devices.roles.Operator) for an action, e.g. "show-board" view=3."""

    action: str
    view: int | None = None


@dataclass(frozen=True)
class Expose:
    """Take one raw frame named ``step_id``; ``group`` is its exposure bracket.

    The remaining fields restate the bench state the frame expects (they go into the journal).
    ``time_s`` is the frame's time from the start of a video block (None for stills).
    """

    step_id: str
    group: str
    block: str
    exposure_s: float
    angle_deg: float
    lights: str
    board_view: int | None = None
    environment: bool = False
    gain: float = 1.0
    time_s: float | None = None


Step = Move | SetLights | Request | Expose


# ----------------------------------------------------------------------------------- blocks
@dataclass(frozen=True)
class StillsBlock:
    name: str
    angles_deg: tuple[float, ...] = (0.0,)
    lights: tuple[str, ...] = ("all",)
    exposures_s: tuple[float, ...] = (0.01,)
    board_views: tuple[int, ...] | None = None
    gain: float = 1.0
    kind: str = field(default="stills", init=False)


@dataclass(frozen=True)
class VideoBlock:
    name: str
    rate_hz: float
    frames: int
    exposure_s: float
    turntable_deg: tuple[float, float] | None = None
    lights: tuple[str, ...] = ("all",)
    gain: float = 1.0
    kind: str = field(default="video", init=False)


Block = StillsBlock | VideoBlock


@dataclass(frozen=True)
class Plan:
    """A validated capture plan. ``steps(channels)`` generates the steps for a K-channel stage."""

    name: str
    blocks: tuple[Block, ...]
    settle_s: float = 0.0
    description: str = ""
    source: str = ""  # the TOML text it was read from (kept in session.json)

    def steps(self, channels: int) -> Iterator[Step]:
        """Yield the plan's steps in order; LED patterns are resolved for ``channels`` LEDs."""
        return iter_steps(self, channels)

    def exposures(self, channels: int) -> list[Expose]:
        """Every Expose step, in order."""
        return [s for s in self.steps(channels) if isinstance(s, Expose)]


# ----------------------------------------------------------------------------------- parsing
def _err(where: str, msg: str) -> ConfigError:
    return ConfigError(f"plan {where}: {msg}")


def _number(where: str, key: str, value: object, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _err(where, f"{key} = {value!r} is not a finite number")
    if positive and value <= 0:
        raise _err(where, f"{key} = {value!r} must be > 0")
    return float(value)


def _numbers(where: str, key: str, value: object, *, positive: bool = False) -> tuple[float, ...]:
    if not isinstance(value, list) or not value:
        raise _err(where, f"{key} must be a non-empty list of numbers, got {value!r}")
    return tuple(_number(where, key, v, positive=positive) for v in value)


def _pattern_syntax(where: str, pattern: object) -> str:
    if not isinstance(pattern, str):
        raise _err(where, f"light pattern {pattern!r} is not a string")
    if pattern in ("all", "off", "each", "environment"):
        return pattern
    m = re.fullmatch(r"led:(\d+)", pattern)
    if m:
        return pattern
    m = re.fullmatch(r"leds:(\d+(?:,\d+)*)", pattern)
    if m:
        idx = [int(i) for i in m.group(1).split(",")]
        if len(set(idx)) != len(idx):
            raise _err(where, f"light pattern {pattern!r} repeats an LED")
        return pattern
    raise _err(
        where,
        f"unknown light pattern {pattern!r}; allowed: 'led:K', 'leds:I,J,...', 'all', 'off', "
        "'each', 'environment'",
    )


def _patterns(where: str, value: object) -> tuple[str, ...]:
    if not isinstance(value, list) or not value:
        raise _err(where, f"lights must be a non-empty list of patterns, got {value!r}")
    return tuple(_pattern_syntax(where, p) for p in value)


def _parse_block(i: int, raw: object) -> Block:
    where = f"block {i + 1}"
    if not isinstance(raw, Mapping):
        raise _err(where, "is not a table")
    name = raw.get("name")
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
        raise _err(where, f"name = {name!r} must be lower-case letters, digits and '_'")
    where = f"block {name!r}"
    kind = raw.get("kind", "stills")
    if kind not in BLOCK_KINDS:
        raise _err(where, f"kind = {kind!r} is unknown; allowed: {', '.join(BLOCK_KINDS)}")
    allowed = _STILLS_KEYS if kind == "stills" else _VIDEO_KEYS
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise _err(where, f"unknown key(s) {unknown} for kind {kind!r}; allowed: {sorted(allowed)}")
    gain = _number(where, "gain", raw.get("gain", 1.0), positive=True)
    lights = _patterns(where, raw.get("lights", ["all"]))
    if kind == "stills":
        views = raw.get("board_views")
        if views is not None:
            if (
                not isinstance(views, list)
                or not views
                or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in views)
            ):
                raise _err(where, f"board_views = {views!r} must be a list of integers >= 0")
            views = tuple(views)
        return StillsBlock(
            name=name,
            angles_deg=_numbers(where, "angles_deg", raw.get("angles_deg", [0.0])),
            lights=lights,
            exposures_s=_numbers(
                where, "exposures_s", raw.get("exposures_s", [0.01]), positive=True
            ),
            board_views=views,
            gain=gain,
        )
    for key in ("rate_hz", "frames", "exposure_s"):
        if key not in raw:
            raise _err(where, f"a video block needs {key}")
    frames = raw["frames"]
    if not isinstance(frames, int) or isinstance(frames, bool) or frames < 1:
        raise _err(where, f"frames = {frames!r} must be an integer >= 1")
    rate = _number(where, "rate_hz", raw["rate_hz"], positive=True)
    exposure = _number(where, "exposure_s", raw["exposure_s"], positive=True)
    if exposure > 1.0 / rate:
        raise _err(where, f"exposure_s = {exposure} s is longer than a frame at {rate} Hz")
    sweep = raw.get("turntable_deg")
    if sweep is not None:
        sweep = _numbers(where, "turntable_deg", sweep)
        if len(sweep) != 2:
            raise _err(where, f"turntable_deg must be [from, to] in deg, got {list(sweep)}")
    if "each" in lights and len(lights) > 1:
        raise _err(where, "'each' must be the only pattern of a video block")
    return VideoBlock(name, rate, frames, exposure, sweep, lights, gain)


def parse_plan(doc: Mapping[str, object], *, source: str = "") -> Plan:
    """Validate a plan document (the parsed TOML) into a :class:`Plan`."""
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise _err("file", f"unknown top-level key(s) {unknown}; allowed: {sorted(_TOP_KEYS)}")
    name = doc.get("name", "plan")
    if not isinstance(name, str):
        raise _err("file", f"name = {name!r} is not a string")
    settle = _number("file", "settle_s", doc.get("settle_s", 0.0))
    if settle < 0:
        raise _err("file", f"settle_s = {settle} must be >= 0")
    raw_blocks = doc.get("block")
    if not isinstance(raw_blocks, list) or not raw_blocks:
        raise _err("file", "has no [[block]] tables; a plan needs at least one")
    blocks = tuple(_parse_block(i, b) for i, b in enumerate(raw_blocks))
    names = [b.name for b in blocks]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise _err("file", f"block names must be unique; repeated: {dup}")
    return Plan(name, blocks, settle, str(doc.get("description", "")), source)


def load_plan(path: str | Path | None = None) -> Plan:
    """Read a plan TOML file; ``None`` is the embedded default plan (capture/defaults/plan.toml)."""
    if path is None:
        text = resources.files("capture").joinpath("defaults/plan.toml").read_text("utf-8")
        where = "default plan"
    else:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"plan {p}: no such file")
        text = p.read_text("utf-8")
        where = str(p)
    return plan_from_toml(text, where=where)


def plan_from_toml(text: str, *, where: str = "plan") -> Plan:
    """Parse plan TOML text (tomllib; nothing is executed)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not valid TOML ({exc})") from exc
    return parse_plan(doc, source=text)


# ----------------------------------------------------------------------------------- steps
def pattern_channels(pattern: str, channels: int) -> tuple[int, ...]:
    """The LED indices (0-based) lit by a pattern; raises LimitError for an LED the stage lacks."""
    if pattern in ("off", "environment"):
        return ()
    if pattern == "all":
        return tuple(range(channels))
    if pattern.startswith("led:"):
        idx = (int(pattern[4:]),)
    elif pattern.startswith("leds:"):
        idx = tuple(int(i) for i in pattern[5:].split(","))
    else:
        raise ConfigError(f"light pattern {pattern!r} cannot be resolved to channels")
    bad = [i for i in idx if i >= channels]
    if bad:
        raise LimitError(
            f"light stage: pattern {pattern!r} uses LED {bad[0]}, but the stage has "
            f"{channels} LEDs (indices 0..{channels - 1})"
        )
    return idx


def _expand(patterns: Sequence[str], channels: int) -> list[str]:
    out: list[str] = []
    for p in patterns:
        if p == "each":
            out.extend(f"led:{k}" for k in range(channels))
        else:
            out.append(p)
    return out


def _slug(pattern: str, channels: int) -> str:
    if pattern.startswith("led:"):
        return f"led{int(pattern[4:]):0{max(2, len(str(channels - 1)))}d}"
    if pattern.startswith("leds:"):
        return "leds" + "_".join(pattern[5:].split(","))
    return "env" if pattern == "environment" else pattern


def _angle_slug(angle: float) -> str:
    return f"a{angle:g}".replace(".", "p")


def _levels(pattern: str, channels: int) -> tuple[float, ...]:
    on = set(pattern_channels(pattern, channels))
    return tuple(1.0 if k in on else 0.0 for k in range(channels))


def _light_steps(pattern: str, channels: int, env_on: bool) -> tuple[list[Step], bool]:
    steps: list[Step] = [SetLights(pattern, _levels(pattern, channels))]
    want_env = pattern == "environment"
    if want_env != env_on:
        steps.append(Request("environment-on" if want_env else "environment-off"))
    return steps, want_env


def iter_steps(plan: Plan, channels: int) -> Iterator[Step]:
    """The steps of ``plan`` for a light stage of ``channels`` LEDs (a generator; deterministic)."""
    if channels < 0:
        raise LimitError(f"light stage: {channels} channels is not a valid count")
    env_on = False
    for block in plan.blocks:
        if isinstance(block, StillsBlock):
            views: Sequence[int | None] = block.board_views or (None,)
            for view in views:
                if view is not None:
                    yield Request("show-board", view)
                for angle in block.angles_deg:
                    yield Move(angle)
                    for pattern in _expand(block.lights, channels):
                        light_steps, env_on = _light_steps(pattern, channels, env_on)
                        yield from light_steps
                        parts = [block.name]
                        if view is not None:
                            parts.append(f"v{view:02d}")
                        parts += [_angle_slug(angle), _slug(pattern, channels)]
                        group = "-".join(parts)
                        for k, t in enumerate(block.exposures_s):
                            yield Expose(
                                f"{group}-e{k}",
                                group,
                                block.name,
                                t,
                                angle,
                                pattern,
                                view,
                                env_on,
                                block.gain,
                            )
                if view is not None:
                    yield Request("hide-board")
        else:
            patterns = _expand(block.lights, channels)
            per = max(1, math.ceil(block.frames / len(patterns)))
            current = None
            angle = 0.0
            if block.turntable_deg is None:
                yield Move(angle)  # the turntable holds still during the block
            for i in range(block.frames):
                t = i / block.rate_hz
                if block.turntable_deg is not None:
                    a0, a1 = block.turntable_deg
                    frac = i / (block.frames - 1) if block.frames > 1 else 0.0
                    angle = a0 + (a1 - a0) * frac
                    yield Move(angle)
                pattern = patterns[min(i // per, len(patterns) - 1)]
                if pattern != current:
                    light_steps, env_on = _light_steps(pattern, channels, env_on)
                    yield from light_steps
                    current = pattern
                sid = f"{block.name}-f{i:05d}"
                yield Expose(
                    sid, sid, block.name, block.exposure_s, angle, pattern, None, env_on,
                    block.gain, t,
                )  # fmt: skip
    if env_on:
        yield Request("environment-off")


# ----------------------------------------------------------------------------------- dry run
# A processed group is a float32 RGB EXR (12 bytes a pixel; ZIP saves ~5% on noisy data) of a
# frame whose raw is a 16-bit mosaic (2 bytes a pixel): 6 bytes processed per raw byte.
PROCESSED_PER_RAW_BYTE = 6.0
# calibration, reconstruct and the report of a session (the default session: 3.6 MB)
RESULTS_BYTES = 5_000_000


def session_bytes(frames: int, groups: int, frame_bytes: int) -> int:
    """The disk a whole session takes: raw frames, one processed EXR per exposure group, and the
    calibration and reconstruction results (the one estimate of `rig doctor` and `--dry-run`;
    docs/benchmarks.md compares it with a real session)."""
    if frame_bytes <= 0:
        return 0
    return int(frames * frame_bytes + groups * frame_bytes * PROCESSED_PER_RAW_BYTE + RESULTS_BYTES)


@dataclass(frozen=True)
class DryRun:
    """What a plan will do on a bench, checked before anything moves.

    ``bytes_needed``: the whole session (:func:`session_bytes`: raw frames x ``frame_bytes``, the
    processed images, the results); ``problems`` lists every limit the plan breaks (empty = the
    plan can run).
    """

    plan: str
    frames: int
    groups: int
    moves: int
    light_changes: int
    operator_requests: int
    blocks: tuple[tuple[str, int], ...]  # (block name, frames)
    frame_bytes: int
    bytes_needed: int
    bytes_free: int | None
    problems: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.problems

    def summary(self) -> str:
        """A human-readable description (what `rig capture --dry-run` prints)."""
        lines = [f"plan {self.plan!r}: {self.frames} frames in {self.groups} groups"]
        lines += [f"  block {name}: {n} frames" for name, n in self.blocks]
        lines.append(
            f"  {self.moves} turntable moves, {self.light_changes} light changes, "
            f"{self.operator_requests} operator requests"
        )
        raw = self.frames * self.frame_bytes
        need = (
            f"  disk: {self.bytes_needed / 1e6:.1f} MB for the session ({raw / 1e6:.1f} MB of raw "
            f"frames at {self.frame_bytes / 1e6:.2f} MB a frame, "
            f"{(self.bytes_needed - raw) / 1e6:.1f} MB processed images and results)"
        )
        if self.bytes_free is not None:
            need += f", {self.bytes_free / 1e6:.0f} MB free"
        lines.append(need)
        lines += [f"  PROBLEM: {p}" for p in self.problems] or ["  all limits checked: ok"]
        return "\n".join(lines)


def dry_run(
    plan: Plan,
    *,
    channels: int,
    angle_limits_deg: tuple[float, float] | None = None,
    exposure_limits_s: tuple[float, float] | None = None,
    frame_bytes: int = 0,
    bytes_free: int | None = None,
) -> DryRun:
    """Walk the plan's steps without touching a device and check every limit.

    ``channels``: LEDs on the light stage; ``angle_limits_deg``: the turntable's [lo, hi] (deg);
    ``exposure_limits_s``: the camera's shortest/longest exposure (s); ``frame_bytes``: the size
    of one raw frame (bytes); ``bytes_free``: free space where the session lives (bytes).
    """
    problems: list[str] = []
    frames = moves = lights = requests = 0
    groups: set[str] = set()
    per_block: dict[str, int] = {}
    ids: set[str] = set()
    last_angle = None
    try:
        steps = list(plan.steps(channels))
    except LimitError as exc:
        problems.append(str(exc))
        steps = []
    for step in steps:
        if isinstance(step, Move):
            if step.angle_deg != last_angle:
                moves += 1
                last_angle = step.angle_deg
            if angle_limits_deg is not None:
                lo, hi = angle_limits_deg
                if not lo <= step.angle_deg <= hi:
                    msg = (
                        f"turntable: {step.angle_deg:g} deg is outside the limits "
                        f"[{lo:g}, {hi:g}] deg"
                    )
                    if msg not in problems:
                        problems.append(msg)
        elif isinstance(step, SetLights):
            lights += 1
        elif isinstance(step, Request):
            requests += 1
        else:
            frames += 1
            groups.add(step.group)
            per_block[step.block] = per_block.get(step.block, 0) + 1
            if step.step_id in ids:
                problems.append(f"plan: step id {step.step_id!r} occurs twice")
            ids.add(step.step_id)
            if exposure_limits_s is not None:
                lo, hi = exposure_limits_s
                if not lo <= step.exposure_s <= hi:
                    msg = (
                        f"camera: exposure {step.exposure_s:g} s is outside the limits "
                        f"[{lo:g}, {hi:g}] s"
                    )
                    if msg not in problems:
                        problems.append(msg)
    needed = session_bytes(frames, len(groups), frame_bytes)
    if bytes_free is not None and needed > bytes_free:
        problems.append(
            f"disk: the session needs {needed / 1e6:.1f} MB but only {bytes_free / 1e6:.1f} MB "
            "are free"
        )
    return DryRun(
        plan.name,
        frames,
        len(groups),
        moves,
        lights,
        requests,
        tuple(per_block.items()),
        frame_bytes,
        needed,
        bytes_free,
        tuple(problems),
    )


def check_plan(plan: Plan, **limits: object) -> DryRun:
    """:func:`dry_run`, raising LimitError listing every problem if the plan breaks a limit."""
    report = dry_run(plan, **limits)  # type: ignore[arg-type]
    if not report.ok:
        raise LimitError(f"plan {plan.name!r} cannot run: " + "; ".join(report.problems))
    return report


__all__ = [
    "BLOCK_KINDS",
    "DryRun",
    "Expose",
    "Move",
    "Plan",
    "Request",
    "SetLights",
    "Step",
    "StillsBlock",
    "VideoBlock",
    "check_plan",
    "dry_run",
    "iter_steps",
    "load_plan",
    "parse_plan",
    "pattern_channels",
    "plan_from_toml",
]
