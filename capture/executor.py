"""Runs a plan's steps against the bench's roles and commits every frame into a session.

The executor knows devices only through rig.devices.roles (Rotator, Lights, Camera, Operator), never a
concrete driver. It walks the plan's steps keeping the bench state the plan asks for; state
changes (moves, lights, operator requests) are applied lazily, right before the next frame that
is not yet committed, so a resumed capture skips committed frames and restores exactly the state
the next frame needs. After a light change it waits ``settle_s`` before exposing. Each frame goes
camera -> ``.incoming/`` -> verified and committed (capture.session).

Stopping: the first Ctrl-C (SIGINT) or SIGTERM lets the frame in flight finish and commit, then
the run stops (``RunReport.interrupted``); a second Ctrl-C aborts at once (the session stays
consistent either way). A camera that does not return a frame within ``camera_timeout_s`` raises
DeviceTimeout; any device error propagates. Everything committed stays; rerunning resumes.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import signal
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from capture.plan import Expose, Move, Plan, Request, SetLights, Step
from capture.session import Session, disk_error, open_session
from rig.devices.roles import Camera, Exposure, Lights, Operator, Rotator
from rig.errors import ConfigError, DeviceError, DeviceTimeout, SessionError
from rig.progress import progress_bar


@dataclass
class Bench:
    """The roles a capture uses. ``turntable``, ``lights``, ``operator`` may be None when a
    plan does not need them (a plan that does is refused before anything moves)."""

    camera: Camera
    turntable: Rotator | None = None
    lights: Lights | None = None
    operator: Operator | None = None

    @property
    def channels(self) -> int:
        return 0 if self.lights is None else int(self.lights.channels)


@dataclass
class RunReport:
    """What a run did. Times in s: ``device_s`` (moves, lights, operator, settling), ``camera_s``
    (exposing and writing the raw file), ``commit_s`` (verify, checksum, rename, journal)."""

    planned: int
    already: int
    taken: int = 0
    interrupted: bool = False
    device_s: float = 0.0
    camera_s: float = 0.0
    commit_s: float = 0.0
    wall_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def committed(self) -> int:
        return self.already + self.taken

    @property
    def complete(self) -> bool:
        return self.committed == self.planned


@dataclass
class _State:
    angle: float | None = None
    levels: tuple[float, ...] | None = None
    pattern: str | None = None
    board: int | None = None
    environment: bool = False
    reached: float | None = None  # the angle the turntable reported (deg)


def plan_fingerprint(plan: Plan) -> str:
    """sha256 of the plan's TOML source (what session.json records to refuse a changed plan)."""
    return hashlib.sha256(plan.source.encode()).hexdigest()


def open_capture_session(
    sessions_dir: str | Path,
    name: str,
    plan: Plan,
    *,
    channels: int,
    config_text: str = "",
    bench: str = "",
) -> Session:
    """Create or resume session ``name`` for ``plan``; a resumed session must have the same plan.

    Records in session.json: the plan (name, TOML, sha256), the planned frame count, the bench
    kind and the rig config text. Every committed frame is checked (size, sha256) against the
    journal; a missing or damaged one is voided so the capture takes it again (the session's
    ``recovery_notes`` say which).
    """
    planned = len(plan.exposures(channels))
    info = {
        "plan_name": plan.name,
        "plan_sha256": plan_fingerprint(plan),
        "plan_toml": plan.source,
        "planned_frames": planned,
        "channels": channels,
        "bench": bench,
        "config_toml": config_text,
        "state": "capturing",
    }
    session = open_session(sessions_dir, name, create=True, info=info, purpose="rig capture")
    recorded = session.info()
    if recorded.get("plan_sha256") != info["plan_sha256"]:
        session.close()
        raise SessionError(
            f"session {name} was started with plan {recorded.get('plan_name')!r} "
            f"(sha256 {str(recorded.get('plan_sha256'))[:12]}); this run asks for plan "
            f"{plan.name!r} (sha256 {info['plan_sha256'][:12]}). Resume it with the same plan, "
            "or capture into a new --session"
        )
    try:  # every committed frame, not only the last few: a missing or damaged one is taken again
        session.recovery_notes.extend(session.reverify_frames())
    except BaseException:
        session.close()
        raise
    return session


class _Stopper:
    """First SIGINT/SIGTERM: stop after the frame in flight; second SIGINT: abort now."""

    def __init__(self, on_first: Callable[[], None] | None = None):
        self.requested = False
        self._on_first = on_first
        self._old: dict[int, object] = {}

    def _handle(self, signum, frame):
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = True
        if self._on_first:
            self._on_first()

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


def _expose_with_deadline(
    camera: Camera, exposure_s: float, dest: Path, timeout_s: float, session_name: str = "?"
):
    """camera.expose in a worker thread; DeviceTimeout if no frame within timeout_s, SessionError
    if the disk is full."""
    box: dict[str, object] = {}

    def work():
        try:
            box["result"] = camera.expose(exposure_s, dest)
        except BaseException as exc:  # handed to the caller's thread
            box["error"] = exc

    worker = threading.Thread(target=work, name="camera-expose", daemon=True)
    worker.start()
    worker.join(timeout_s)
    if worker.is_alive():
        raise DeviceTimeout(
            f"camera: no frame within {timeout_s:g} s of asking for a {exposure_s:g} s exposure "
            "(the camera stopped answering)"
        )
    if "error" in box:
        err = box["error"]
        if isinstance(err, DeviceError | SessionError | ConfigError):
            raise err
        if isinstance(err, OSError) and err.errno in (errno.ENOSPC, errno.EDQUOT):
            with contextlib.suppress(OSError):
                dest.unlink()  # whatever part of the frame the camera managed to write
            raise disk_error(f"the camera's frame {dest.name}", err, session_name) from err
        raise DeviceError(f"camera: exposing failed ({err!r})") from err  # type: ignore[misc]
    result = box.get("result")
    if not isinstance(result, Exposure):
        raise DeviceError(f"camera: expose returned {result!r}, not an Exposure")
    return result


def _needs(steps: Iterable[Step], bench: Bench) -> None:
    for step in steps:
        if isinstance(step, Move) and bench.turntable is None and step.angle_deg != 0.0:
            raise ConfigError(
                f"plan moves the turntable to {step.angle_deg:g} deg, but the bench has none"
            )
        if isinstance(step, SetLights) and bench.lights is None and any(step.levels):
            raise ConfigError(f"plan sets lights {step.pattern!r}, but the bench has no lights")
        if isinstance(step, Request) and bench.operator is None:
            raise ConfigError(f"plan asks the operator to {step.action!r}, but there is none")


def run_plan(
    plan: Plan,
    session: Session,
    bench: Bench,
    *,
    camera_timeout_s: float = 60.0,
    progress: bool = True,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.perf_counter,
    stop_after: int | None = None,
    settle_sleep: Callable[[float], None] | None = None,
) -> RunReport:
    """Run ``plan`` into ``session`` on ``bench``; returns a :class:`RunReport`.

    Frames already committed in the session are skipped (resume). ``stop_after`` stops after that
    many new frames (as a Ctrl-C would). ``settle_sleep`` waits out the plan's ``settle_s``
    after a light change (default ``sleep``; a simulated bench passes its virtual clock's, so
    its LEDs settle without real waiting). Raises DeviceError / DeviceTimeout / SessionError on a
    fault; the session keeps every frame committed before it.
    """
    steps = list(plan.steps(bench.channels))
    _needs(steps, bench)
    exposes = [s for s in steps if isinstance(s, Expose)]
    report = RunReport(
        planned=len(exposes), already=sum(session.is_committed(s.step_id) for s in exposes)
    )
    report.notes.extend(session.recovery_notes)
    want, have = _State(), _State()
    suffix = str(getattr(bench.camera, "suffix", ".dng"))  # the camera's raw file type
    t_start = clock()
    video_t0: dict[str, float] = {}
    bar = progress_bar(
        mode=progress,
        total=report.planned,
        initial=report.already,
        unit="frame",
        desc=f"capture {session.name}",
    )

    def announce():
        bar.write("stopping after the frame in flight (Ctrl-C again to abort now)", file=sys.stderr)

    try:
        with _Stopper(announce) as stopper:
            for step in steps:
                if isinstance(step, Move):
                    want.angle = step.angle_deg
                elif isinstance(step, SetLights):
                    want.levels, want.pattern = step.levels, step.pattern
                elif isinstance(step, Request):
                    if step.action == "show-board":
                        want.board = step.view
                    elif step.action == "hide-board":
                        want.board = None
                    elif step.action in ("environment-on", "environment-off"):
                        want.environment = step.action == "environment-on"
                elif not session.is_committed(step.step_id):
                    if stopper.requested or (stop_after is not None and report.taken >= stop_after):
                        report.interrupted = True
                        break
                    t0 = clock()
                    reached = _sync(bench, want, have, plan.settle_s, settle_sleep or sleep)
                    if step.time_s is not None:  # video: keep the frame rate
                        base = video_t0.setdefault(step.block, clock() - step.time_s)
                        delay = base + step.time_s - clock()
                        if delay > 0:
                            sleep(delay)
                    t1 = clock()
                    # a unique in-flight name: a late write from a camera that timed out
                    # can never land on the name a retry uses
                    dest = session.incoming_path(f"{step.step_id}~{uuid.uuid4().hex[:8]}", suffix)
                    exposure = _expose_with_deadline(
                        bench.camera, step.exposure_s, dest, camera_timeout_s, session.name
                    )
                    t2 = clock()
                    record = asdict(step)
                    record.pop("step_id")
                    record.update(
                        angle_reached_deg=reached,
                        exposure_s=float(exposure.exposure_s),
                        exposure_asked_s=step.exposure_s,
                        gain=float(exposure.gain),
                        camera=dict(exposure.metadata),
                    )
                    session.commit_frame(step.step_id, exposure.path, record)
                    t3 = clock()
                    report.device_s += t1 - t0
                    report.camera_s += t2 - t1
                    report.commit_s += t3 - t2
                    report.taken += 1
                    bar.update(1)
            if stopper.requested and report.committed < report.planned:
                report.interrupted = True
    finally:
        bar.close()
        report.wall_s = clock() - t_start
        if bench.lights is not None:
            with contextlib.suppress(Exception):
                bench.lights.all_off()
    if report.complete:
        session.update_info(state="complete")
    return report


def _sync(bench: Bench, want: _State, have: _State, settle_s: float, sleep) -> float | None:
    """Bring the bench to ``want``; returns the turntable angle reached (deg) or None."""
    if bench.operator is not None:
        if want.environment != have.environment:
            bench.operator.request("environment-on" if want.environment else "environment-off")
            have.environment = want.environment
        if want.board != have.board:
            if want.board is None:
                bench.operator.request("hide-board")
            else:
                bench.operator.request("show-board", view=want.board)
            have.board = want.board
    if bench.turntable is not None and want.angle is not None and want.angle != have.angle:
        have.reached = float(bench.turntable.move_to(want.angle))
        have.angle = want.angle
    if bench.lights is not None and want.levels is not None and want.levels != have.levels:
        bench.lights.set_levels(dict(enumerate(want.levels)))
        have.levels, have.pattern = want.levels, want.pattern
        if settle_s > 0:
            sleep(settle_s)
    return have.reached


__all__ = [
    "Bench",
    "RunReport",
    "open_capture_session",
    "plan_fingerprint",
    "run_plan",
]
