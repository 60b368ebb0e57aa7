"""Fault soak and latency of the serial device layer (issue 3).

Part 1 (in-process, virtual clock): N host operations (absolute and relative turntable moves,
position queries, light patterns, single-channel levels, level read-backs) against the simulated
turntable and light stage with 1% of bytes corrupted and 1% dropped in both directions, plus
random disconnects and reboots. Every operation is checked against the simulated devices' physical
state: a move reported done must have put the table at its target (else a WRONG move); no
operation may move the table away from the angle the host last established; a relative move must
be executed by the firmware at most once (else a DUPLICATED relative action); lights reported set
must be what the stage shows. At the end the host closes (LEDs must be off) and, in a second run,
simply goes silent (the watchdog must turn them off). The same faults are run twice side by side:
with the link's bounded retries, and with retries = 0 (each garbled exchange fails at once).

Part 1b (GRBL dialect, `soak_grbl`): the same kind of soak against the simulated GRBL 1.1h
(unplug, power loss, late replies, holds and resets from outside, hard limits, stops), checking
every success against the simulated table. Part 1c: both dialects over ``--seeds`` seeds with
retries on and off; every safety count must be 0 in every run.

Part 2 (pty, real clock, no faults): round-trip latency of one command through the real pyserial
path, and emergency-stop latency (stop() called -> the firmware has halted the table; and -> the
host's move_to has returned Stopped).

    python bench/soak_devices.py [--commands 10000] [--seed 1] [--seeds 20] [--write-docs]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import sys
import threading
import time
from pathlib import Path

import numpy as np
from _machine import machine
from tqdm import tqdm

from rig.bench import open_devices
from rig.config import load_config
from rig.devices.lightstage import LightStage
from rig.devices.link import Stopped
from rig.devices.turntable import Turntable
from rig.errors import RigError
from sim.clock import RealClock
from sim.faults import FaultPlan
from sim.lightstage import SimLightStage
from sim.serial_sim import serve_pty
from sim.turntable import SimTurntable

TOL = 1e-3  # deg: the firmware reports to 0.001 deg


def soak(n_ops: int, seed: int, retries: int, plan: FaultPlan) -> dict[str, float]:
    cfg = load_config(None)
    cfg = dataclasses.replace(
        cfg,
        turntable=dataclasses.replace(cfg.turntable, retries=20),
        lightstage=dataclasses.replace(cfg.lightstage, retries=20),
    )
    rng = np.random.default_rng(seed)
    c = dict.fromkeys(
        [
            "ops",
            "ops failed",
            "moves ok",
            "wrong moves",
            "wrong positions",
            "unasked motion",
            "relative moves",
            "relative refused",
            "duplicated relative",
            "light ops ok",
            "wrong lights",
            "open retries",
        ],
        0,
    )
    failures: dict[str, int] = {}
    devices = None
    for attempt in range(20):  # even the first handshake runs through the faults
        try:
            devices = open_devices(
                cfg, sim=True, faults=dataclasses.replace(plan, seed=seed + attempt)
            )
            break
        except RigError:
            c["open retries"] += 1
    assert devices is not None, "could not open the simulated bench through the faults"
    table: Turntable = devices.turntable  # type: ignore[assignment]
    lights: LightStage = devices.lights  # type: ignore[assignment]
    sim_t, sim_l = devices.sim.turntable, devices.sim.lightstage
    k = lights.channels
    table.link.retries = lights.link.retries = retries  # (opened with retries, then the setting)

    def moveby_executions() -> int:
        return sum(1 for f in sim_t.executed if f.word == "MOVEBY")

    for _ in tqdm(range(n_ops), desc="soak", file=sys.stderr, mininterval=1.0):
        c["ops"] += 1
        op = rng.choice(
            ["move", "moveby", "pos", "pattern", "set", "get"], p=[0.3, 0.1, 0.1, 0.25, 0.15, 0.1]
        )
        try:
            if op == "move":
                target = float(np.round(rng.uniform(-180, 180), 3))
                reached = table.move_to(target)
                c["moves ok"] += 1
                if abs(reached - target) > TOL or abs(sim_t.angle_deg - target) > TOL:
                    c["wrong moves"] += 1
                    _report(f"move to {target}", sim_t.angle_deg, reached)
            elif op == "moveby":
                c["relative moves"] += 1
                here = sim_t.angle_deg
                delta = float(np.round(rng.uniform(-20, 20), 3))
                if not -180 <= here + delta <= 180:
                    delta = -delta
                before = moveby_executions()
                try:
                    table.move_by(delta)
                    # from where the firmware began it (the table may still have been moving
                    # when this operation started, left so by an operation that failed)
                    base = sim_t.last_moveby_from if moveby_executions() > before else here
                    if abs(sim_t.angle_deg - (base + delta)) > TOL:
                        c["wrong moves"] += 1
                        _report(f"move by {delta} from {base}", sim_t.angle_deg, base + delta)
                except RigError:
                    c["relative refused"] += 1
                    raise
                finally:
                    c["duplicated relative"] += max(0, moveby_executions() - before - 1)
            elif op == "pos":
                at_rest = not sim_t.moving  # (an earlier failed operation may have left it moving)
                got = table.position()
                if at_rest and not sim_t.moving and abs(got - sim_t.firmware_deg) > TOL:
                    c["wrong positions"] += 1
                    _report("position", sim_t.firmware_deg, got)
            elif op == "pattern":
                name = rng.choice(["led", "ring", "all", "off"], p=[0.7, 0.1, 0.1, 0.1])
                name = {"led": f"led:{rng.integers(k)}", "ring": f"ring:{rng.integers(3)}"}.get(
                    name, name
                )
                lights.pattern(str(name))
                c["light ops ok"] += 1
                if not np.array_equal(sim_l.levels, lights.levels):
                    c["wrong lights"] += 1
                    _report(f"pattern {name}", sim_l.levels, lights.levels)
            elif op == "set":
                lights.set_levels({int(rng.integers(k)): float(np.round(rng.uniform(0, 1), 3))})
                c["light ops ok"] += 1
                if not np.array_equal(sim_l.levels, lights.levels):
                    c["wrong lights"] += 1
                    _report("set", sim_l.levels, lights.levels)
            else:
                got = lights.read_levels()
                c["light ops ok"] += 1
                if not np.array_equal(got, sim_l.levels):
                    c["wrong lights"] += 1
                    _report("get", sim_l.levels, got)
            # nothing may have moved the table away from where this host put it
            where = table.established_deg
            if op in ("pos", "pattern", "set", "get") and where is not None:
                if abs(sim_t.angle_deg - where) > TOL:
                    c["unasked motion"] += 1
                    _report(f"table moved during {op}", sim_t.angle_deg, where)
        except RigError as exc:
            c["ops failed"] += 1
            kind = _kind(exc)
            failures[kind] = failures.get(kind, 0) + 1
            if op in ("move", "moveby", "pos"):
                try:  # re-establish a known state, as a capture would
                    table.home()
                except RigError:
                    pass
    link_t, link_l = table.link.stats, lights.link.stats
    for name in (
        "commands",
        "sent",
        "retried",
        "recovered",
        "failed",
        "naks",
        "garbled",
        "stale",
        "reboots",
        "reconnects",
    ):
        c[f"link {name}"] = getattr(link_t, name) + getattr(link_l, name)
    inj_t, inj_l = devices.sim.turntable_port.faults, devices.sim.lightstage_port.faults
    c["bytes corrupted"] = inj_t.corrupted + inj_l.corrupted
    c["bytes dropped"] = inj_t.dropped + inj_l.dropped
    c["disconnects injected"] = inj_t.disconnects + inj_l.disconnects
    c["reboots injected"] = inj_t.reboots + inj_l.reboots
    c["device reboots"] = sim_t.boots + sim_l.boots
    # the host stops: close (everything off), then check again after the watchdog period
    c["LEDs lit before close"] = int(_try(lambda: lights.pattern("all")))
    close_ok = _try(devices.close)
    c["close raised"] = int(not close_ok)
    c["LEDs on after close"] = int(np.count_nonzero(sim_l.levels))
    devices.sim.clock.sleep(cfg.lightstage.watchdog_s + 0.1)
    c["LEDs on after watchdog"] = int(np.count_nonzero(sim_l.levels))
    c["failures"] = failures  # type: ignore[assignment]
    return c


GRBL_PLAN = FaultPlan(
    disconnect=0.002, reboot=0.004, late=0.01, late_s=0.8, latency_s=0.002, jitter_s=0.01
)
"""GRBL has no checksum: a corrupted G-code byte is a different command nobody can detect, so the
GRBL soak injects what a sound USB link does suffer: unplugging, power loss (often mid-move),
late replies (1% of replies 0.8 s late, past the 0.5 s deadline) and jitter; at the firmware,
lost replies (`GRBL_REPLY_LOSS` of the reply lines: an ``ok``, an ``error``, a status report, a
``[GC:...]``/``[G92:...]`` answer, at random); and at the device, holds and resets from outside
(the hold and reset buttons, another program), hard-limit alarms, and stops asked by this host,
all at random moments of a move."""
GRBL_REPLY_LOSS = 0.01


def soak_grbl(
    n_ops: int, seed: int, retries: int, plan: FaultPlan, reply_loss: float = GRBL_REPLY_LOSS
) -> dict[str, object]:
    """The GRBL dialect's soak: every reported success is checked against the simulated table.

    *wrong moves*: a move reported done with the table more than half a step from the target;
    *wrong positions reported*: a position, or a status at rest reported as homed, that is not
    where the table physically is (after a reset, power loss or alarm the driver must say it does
    not know); *homings sent twice*: within one host call, a homing cycle started on a board
    already homed since its last reset (a ``$H`` repeated because its reply was lost or late);
    *unasked motion*: the table moved during a query; *desync replies*: replies the driver could
    not match to a line (each then resynchronised).
    """
    cfg = load_config(None)
    cfg = dataclasses.replace(
        cfg, turntable=dataclasses.replace(cfg.turntable, dialect="grbl", retries=retries)
    )
    rng = np.random.default_rng(seed)
    keys = ["ops", "ops failed", "moves ok", "homes ok", "wrong moves", "wrong positions reported"]
    keys += ["homings sent twice", "unasked motion", "desync replies", "late replies matched"]
    keys += ["stops asked", "stops ok", "holds from outside", "resets from outside"]
    keys += ["hard-limit alarms", "position lost reported", "re-homes after a reset"]
    c: dict[str, object] = dict.fromkeys(keys, 0)
    failures: dict[str, int] = {}
    devices = None
    for attempt in range(20):
        try:
            devices = open_devices(
                cfg, sim=True, faults=dataclasses.replace(plan, seed=seed + attempt)
            )
            break
        except RigError:
            pass
    assert devices is not None, "could not open the simulated GRBL bench through the faults"
    table = devices.turntable
    sim_t = devices.sim.turntable
    fw = sim_t.grbl
    fw.lose_replies(reply_loss, seed)
    tol = 0.5 / fw.settings[100] + 1e-3  # half a step + the report's rounding

    def count(key: str, n: int = 1) -> None:
        c[key] = int(c[key]) + n  # type: ignore[call-overload]

    def call(fn):
        """One host call; counts homing cycles it started on a board already homed."""
        first = len(fw.homing_starts)
        try:
            return fn()
        finally:
            twice = sum(1 for _, homed in fw.homing_starts[first + 1 :] if homed)
            if twice:
                count("homings sent twice", twice)
                _report("homing started again on a homed board", fw.homing_starts[first:], fn)

    for _ in tqdm(range(n_ops), desc="soak grbl", file=sys.stderr, mininterval=1.0):
        count("ops")
        op = str(
            rng.choice(
                ["move", "pos", "status", "home", "stop", "hold", "reset", "alarm"],
                p=[0.4, 0.15, 0.1, 0.05, 0.09, 0.07, 0.07, 0.07],
            )
        )
        started, before = sim_t.moves_started, sim_t.angle_deg
        hooks = []
        if op in ("stop", "hold", "reset", "alarm"):
            at = float(rng.uniform(0.05, 0.95))
            fired: list[int] = []

            def inject(op: str = op, at: float = at, fired: list[int] = fired) -> None:
                m = fw.motion
                if fired or m is None or fw.state != "Run":
                    return
                if (sim_t.clock.now() - m.t0) < at * (m.end - m.t0):
                    return
                fired.append(1)
                if op == "stop":
                    count("stops asked")
                    table.stop()  # as from the Ctrl-C handler or another thread
                elif op == "hold":
                    count("holds from outside")
                    fw.receive(b"!")
                elif op == "reset":
                    count("resets from outside")
                    fw.soft_reset()
                else:
                    count("hard-limit alarms")
                    sim_t.inject_alarm("LIMIT")

            hooks = [inject]
            table.idle_hooks.extend(hooks)
        resets = table.resets_seen
        try:
            if op in ("move", "stop", "hold", "reset", "alarm"):
                target = float(np.round(rng.uniform(-180, 180), 3))
                try:
                    reached = call(lambda target=target: table.move_to(target))
                except Stopped:
                    if op == "stop":
                        count("stops ok")
                    if sim_t.moving:
                        count("wrong moves")
                        _report("stopped but moving", sim_t.angle_deg, None)
                else:
                    count("moves ok")
                    if abs(sim_t.angle_deg - target) > tol or abs(reached - target) > tol:
                        count("wrong moves")
                        _report(f"move to {target}", sim_t.angle_deg, reached)
            elif op == "home":
                call(table.home)
                count("homes ok")
                if abs(sim_t.angle_deg - cfg.turntable.home_deg) > tol or not fw.homed:
                    count("wrong moves")
                    _report("home", sim_t.angle_deg, cfg.turntable.home_deg)
            elif op == "pos":
                got = call(table.position)
                if abs(got - sim_t.angle_deg) > tol:
                    count("wrong positions reported")
                    _report("position", sim_t.angle_deg, got)
            else:
                st = call(table.status)
                if st.homed and st.state == "IDLE" and abs(st.position_deg - sim_t.angle_deg) > tol:
                    count("wrong positions reported")
                    _report("status", sim_t.angle_deg, st)
            if op in ("pos", "status") and (
                sim_t.moves_started != started or abs(sim_t.angle_deg - before) > 1e-9
            ):
                count("unasked motion")
                _report(f"table moved during {op}", sim_t.angle_deg, before)
        except RigError as exc:
            count("ops failed")
            if "position is lost" in str(exc) or "not homed" in str(exc) or "unknown" in str(exc):
                count("position lost reported")
            kind = _kind(exc)
            failures[kind] = failures.get(kind, 0) + 1
            try:  # re-establish a known state, as a capture would
                call(table.home)
            except RigError:
                pass
        finally:
            for h in hooks:
                table.idle_hooks.remove(h)
        c["re-homes after a reset"] = int(c["re-homes after a reset"]) + max(
            0, table.resets_seen - resets
        )
        where = table.established_deg
        if where is not None and not sim_t.moving and abs(where - sim_t.angle_deg) > tol:
            count("wrong positions reported")
            _report(f"established after {op}", sim_t.angle_deg, where)
    c["desync replies"] = table.stray_replies
    c["late replies matched"] = table.late_replies
    inj = devices.sim.turntable_port.faults
    c["replies lost (firmware)"] = fw.replies_dropped
    c["replies the driver missed"] = table.lost_replies
    c["unplugs injected"] = inj.disconnects
    c["power losses injected"] = inj.reboots
    c["late replies injected"] = inj.late
    c["device reboots"] = sim_t.boots
    c["homing cycles run"] = fw.homings
    _try(devices.close)
    c["failures"] = failures
    return c


def crash_run(seed: int, plan: FaultPlan) -> int:
    """Light everything, then the host dies without closing: LEDs on after the watchdog period."""
    cfg = dataclasses.replace(
        load_config(None),
        lightstage=dataclasses.replace(load_config(None).lightstage, retries=20),
        turntable=dataclasses.replace(load_config(None).turntable, retries=20),
    )
    d = open_devices(cfg, sim=True, faults=dataclasses.replace(plan, seed=seed))
    d.lights.pattern("all")
    assert d.sim.lightstage.any_on
    d.sim.clock.sleep(cfg.lightstage.watchdog_s + 0.1)  # nobody talks any more
    return int(np.count_nonzero(d.sim.lightstage.levels))


def _report(what: str, device: object, host: object) -> None:
    """A violation, to stderr, for whoever reads the run (the counts go in the table)."""
    print(f"\nVIOLATION {what}: device {device!r} host {host!r}", file=sys.stderr)


def _kind(exc: RigError) -> str:
    """A failure's class, for counting: the device, the command word and what went wrong."""
    text = str(exc)
    who = text.split(":", 1)[0]
    patterns = [
        (
            r"(MOVEBY|relative)",
            "outcome is unknown",
            "relative move not repeated (outcome unknown)",
        ),
        (r"MOVEBY", "reset during", "relative move not repeated (device reset)"),
        (r"no valid reply to (\S+)", "", "no valid reply to {0} within the retries"),
        (r"(the angle is unknown)", "", "{0}: not homed (refused)"),
        (r"(no answer to the \$G sentinel)", "", "{0} (timeout)"),
        (r"(GRBL is in alarm)", "", "{0} (refused to move)"),
        (r"(homing aborted)", "", "{0} (a reset during homing)"),
        (r"refused: '(\w+)", "", "refused: {0}"),
        (r"(alarm \w+)", "", "{0}"),
        (r"(ALARM:\d+) during", "", "GRBL {0} during a move"),
        (r"(ALARM:\d+)", "", "GRBL {0}"),
        (r"(position is lost|not homed since)", "", "{0} (refused to move)"),
        (r"(no reply to|no status report)", "", "{0} (timeout)"),
        (r"(did not come back)", "", "port {0}"),
        (r"(keeps resetting)", "", "device {0}"),
    ]
    for pattern, must, label in patterns:
        m = re.search(pattern, text)
        if m and must in text:
            return f"{who}: {label.format(*m.groups())}"
    return f"{who}: {type(exc).__name__}: {text[:80]}"


def _try(fn) -> bool:
    try:
        fn()
        return True
    except RigError:
        return False


def latency(n: int, n_stops: int) -> dict[str, float]:
    cfg = load_config(None)
    fast = {"speed_deg_s": 720.0, "accel_deg_s2": 7200.0}  # the stop latency does not depend on it
    cfg = dataclasses.replace(cfg, turntable=dataclasses.replace(cfg.turntable, **fast))
    clock = RealClock()
    sim_t = SimTurntable(clock, boot_s=0.0, **fast)
    sim_l = SimLightStage(clock, boot_s=0.0)
    out: dict[str, float] = {}
    with serve_pty(sim_t) as st, serve_pty(sim_l) as sl:
        table = Turntable.from_url(st.path, cfg.turntable)
        lights = LightStage.from_url(sl.path, cfg.lightstage)
        table.connect()
        lights.connect()
        table.home()
        for label, fn in (
            ("POS? round trip", table.position),
            ("SET round trip", lambda: lights.set_levels({3: 0.5})),
        ):
            times = []
            for _ in range(n):
                t0 = time.perf_counter()
                fn()
                times.append(time.perf_counter() - t0)
            out[f"{label} median ms"] = 1e3 * float(np.median(times))
            out[f"{label} p99 ms"] = 1e3 * float(np.percentile(times, 99))
        dev, host = [], []
        rng = np.random.default_rng(0)
        for _ in range(n_stops):
            result: dict[str, float] = {}

            def run(target: float, result: dict[str, float] = result) -> None:
                try:
                    table.move_to(target)
                except Stopped:
                    result["host"] = time.monotonic()

            target = -150.0 if sim_t.angle_deg > 0 else 150.0  # >= 150 deg: about 0.3 s
            th = threading.Thread(target=run, args=(target,))
            th.start()
            while not sim_t.moving:
                time.sleep(0.0005)
            time.sleep(float(rng.uniform(0.01, 0.15)))
            t0 = time.monotonic()
            table.stop()
            th.join(10)
            if "host" not in result:  # the move ended before the stop: not a stop trial
                continue
            dev.append(sim_t.last_estop_at - t0)
            host.append(result["host"] - t0)
        out["stop trials"] = float(len(dev))
        out["ESTOP -> firmware halted median ms"] = 1e3 * float(np.median(dev))
        out["ESTOP -> firmware halted max ms"] = 1e3 * float(np.max(dev))
        out["ESTOP -> host sees STOPPED median ms"] = 1e3 * float(np.median(host))
        out["ESTOP -> host sees STOPPED max ms"] = 1e3 * float(np.max(host))
        table.close()
        lights.close()
    return out


RIG_SAFETY = ["wrong moves", "wrong positions", "unasked motion", "duplicated relative"]
RIG_SAFETY += ["wrong lights", "LEDs on after close", "LEDs on after watchdog"]
GRBL_SAFETY = ["wrong moves", "wrong positions reported", "homings sent twice", "unasked motion"]


def seeds_table(n_seeds: int, n_ops: int, plan: FaultPlan) -> list[str]:
    """Both dialects over seeds 1..n_seeds, retries on and off: safety counts per run."""
    runs = [
        ("rig", 20, lambda seed, r: soak(n_ops, seed, r, dataclasses.replace(plan, seed=seed))),
        ("rig", 0, lambda seed, r: soak(n_ops, seed, r, dataclasses.replace(plan, seed=seed))),
        (
            "grbl",
            3,
            lambda seed, r: soak_grbl(n_ops, seed, r, dataclasses.replace(GRBL_PLAN, seed=seed)),
        ),
        (
            "grbl",
            0,
            lambda seed, r: soak_grbl(n_ops, seed, r, dataclasses.replace(GRBL_PLAN, seed=seed)),
        ),
    ]
    out = [
        f"Seeds 1-{n_seeds}, {n_ops} host operations per run, each dialect with retries on and "
        "off (rig: 20 / 0 resends, its byte-fault plan above; GRBL: `retries` 3 / 0, the GRBL "
        "plan above). A violation is any of the safety rows of the two tables above.",
        "",
        "| dialect | retries | runs | runs with a violation | violations (all runs) | ops failed (min-max per run) | wall s |",
        "|---|---:|---:|---:|---:|---|---:|",
    ]
    for dialect, retries, run in runs:
        bad_runs = total = 0
        failed = []
        t0 = time.perf_counter()
        for seed in range(1, n_seeds + 1):
            c = run(seed, retries)
            keys = RIG_SAFETY if dialect == "rig" else GRBL_SAFETY
            v = sum(int(c[k]) for k in keys)
            if dialect == "rig":
                v -= int(c["LEDs on after close"]) if int(c["close raised"]) else 0
            total += v
            bad_runs += v > 0
            failed.append(int(c["ops failed"]))
            if v:
                print(f"\nVIOLATIONS {dialect} retries {retries} seed {seed}: {v}", file=sys.stderr)
        wall = time.perf_counter() - t0
        out.append(
            f"| {dialect} | {retries} | {n_seeds} | {bad_runs} | {total} | "
            f"{min(failed)}-{max(failed)} | {wall:.0f} |"
        )
    return out


def grbl_report(n_ops: int, seed: int, n_seeds: int, seed_ops: int) -> str:
    """The GRBL soak alone (issue 26): one run with retries 3 and 0, then seeds 1..n_seeds."""
    gplan = dataclasses.replace(GRBL_PLAN, seed=seed)
    t0 = time.perf_counter()
    g_on = soak_grbl(n_ops, seed, retries=3, plan=gplan)
    t_on = time.perf_counter() - t0
    g_off = soak_grbl(n_ops, seed, retries=0, plan=gplan)
    p = GRBL_PLAN
    lines = [
        f"The simulated GRBL 1.1h behind `rig.devices.grbl`, {n_ops} host operations per run "
        "(absolute moves 40 %, positions, statuses, homes, and moves during which this host "
        "stops, or a hold, a soft reset or a hard-limit alarm comes from outside, at a random "
        f"moment). Faults: {GRBL_REPLY_LOSS:.0%} of reply lines lost at random (an `ok`, an "
        f"`error`, a status report, a `[...]` answer); {p.late:.0%} of reply chunks "
        f"{p.late_s} s late (past the 0.5 s deadline); per host line {p.disconnect:.1%} unplug, "
        f"{p.reboot:.1%} power loss; latency {p.latency_s * 1000:.0f} ms + "
        f"{p.jitter_s * 1000:.0f} ms jitter. Seed {seed}; wall time with retries: {t_on:.1f} s.",
        "",
        "| count | retries = 3 | retries = 0 |",
        "|---|---:|---:|",
    ]
    lines += [f"| {k} | {g_on[k]} | {g_off[k]} |" for k in g_on if k != "failures"]
    lines += [
        "",
        "Failures of the run with retries (each op that raised; the soak then homes):",
        "",
    ]
    lines += [
        f"- {n} x `{k}`"
        for k, n in sorted(g_on["failures"].items(), key=lambda x: -x[1])  # type: ignore[union-attr]
    ] or ["- none"]
    if n_seeds:
        lines += [
            "",
            f"Seeds 1-{n_seeds}, {seed_ops} operations per run; a violation is any of "
            f"{', '.join(GRBL_SAFETY)}:",
            "",
            "| retries | runs | runs with a violation | violations | ops failed (min-max) | "
            "replies lost (all runs) | homing cycles (all runs) | wall s |",
            "|---:|---:|---:|---:|---|---:|---:|---:|",
        ]
        for retries in (3, 0):
            t0 = time.perf_counter()
            runs = [
                soak_grbl(seed_ops, k, retries, dataclasses.replace(GRBL_PLAN, seed=k))
                for k in range(1, n_seeds + 1)
            ]
            v = [sum(int(c[k]) for k in GRBL_SAFETY) for c in runs]
            failed = [int(c["ops failed"]) for c in runs]
            lost = sum(int(c["replies lost (firmware)"]) for c in runs)
            homings = sum(int(c["homing cycles run"]) for c in runs)
            lines.append(
                f"| {retries} | {n_seeds} | {sum(x > 0 for x in v)} | {sum(v)} | "
                f"{min(failed)}-{max(failed)} | {lost} | {homings} | "
                f"{time.perf_counter() - t0:.0f} |"
            )
    lines += [
        "",
        f"Machine: {machine()}; load average {os.getloadavg()[0]:.1f} at the end. Command: "
        f"`python bench/soak_devices.py --grbl-only --commands {n_ops} --seed {seed} "
        f"--seeds {n_seeds} --seed-commands {seed_ops}`.",
    ]
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--commands", type=int, default=10_000, help="host operations per soak")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--seeds", type=int, default=20, help="seeds of the multi-seed table (0: none)")
    ap.add_argument("--seed-commands", type=int, default=2000, help="operations per seed run")
    ap.add_argument("--latency-n", type=int, default=2000)
    ap.add_argument("--stops", type=int, default=40)
    ap.add_argument(
        "--write-docs", action="store_true", help="write the table into docs/benchmarks.md"
    )
    ap.add_argument("--grbl-only", action="store_true", help="the GRBL soak alone (issue 26)")
    args = ap.parse_args()
    if args.grbl_only:
        print(grbl_report(args.commands, args.seed, args.seeds, args.seed_commands))
        return 0
    plan = FaultPlan(
        drop=0.01, corrupt=0.01, disconnect=0.0005, reboot=0.0005, down_s=0.5, seed=args.seed
    )
    t0 = time.perf_counter()
    robust = soak(args.commands, args.seed, retries=20, plan=plan)
    t_robust = time.perf_counter() - t0
    naive = soak(args.commands, args.seed, retries=0, plan=plan)
    crash = crash_run(args.seed, plan)
    gplan = dataclasses.replace(GRBL_PLAN, seed=args.seed)
    t0 = time.perf_counter()
    g_on = soak_grbl(args.commands, args.seed, retries=3, plan=gplan)
    t_grbl = time.perf_counter() - t0
    g_off = soak_grbl(args.commands, args.seed, retries=0, plan=gplan)
    multi = seeds_table(args.seeds, args.seed_commands, plan) if args.seeds else []
    lat = latency(args.latency_n, args.stops)

    keys = [k for k in robust if k != "failures"]
    lines = [
        "### Rig dialect",
        "",
        f"Fault soak: {args.commands} host operations per run, in-process simulated devices on a "
        f"virtual clock; faults per byte: {plan.corrupt:.0%} corrupted, {plan.drop:.0%} dropped "
        f"(both directions); per host line: {plan.disconnect:.2%} disconnect ({plan.down_s} s), "
        f"{plan.reboot:.2%} reboot (within 0.5 s, often mid-move); seed {args.seed}. "
        f"Wall time of the recovering run: {t_robust:.1f} s.",
        "",
        "| count | bounded retries (20) | retries = 0 |",
        "|---|---:|---:|",
    ]
    lines += [f"| {k} | {robust[k]} | {naive[k]} |" for k in keys]
    lines += [
        "",
        "What the rows mean: *ops* are host operations (the driver calls a capture makes); "
        "*wrong moves*: a move reported done with the table elsewhere (checked against the "
        "simulated table's physical angle); *wrong positions*: a position read at rest that "
        "differs from the table's; *unasked motion*: the table not where this host last put it "
        "after a non-motion operation; *duplicated relative*: a relative move the firmware "
        "executed more than once; *wrong lights*: levels the host believes set that the stage "
        "does not show. *relative refused* counts relative moves whose outcome became unknown "
        "(a garbled or lost reply): by design they are never repeated; the driver waits for the "
        "table to stop and raises with its position. *link* rows are protocol exchanges summed "
        "over both links (commands include re-handshakes and keep-alive PINGs; *sent* counts "
        "lines; *recovered*: commands that succeeded after a resend, a reboot or a reconnect). "
        "With retries = 0 the same faults make most operations fail, but the safety counts stay "
        "at zero: a failure is reported, never a wrong state. *LEDs on after close* counts only "
        "when the close itself succeeded (with retries = 0 a garbled OFF makes `close` raise, "
        "and the watchdog row is what then keeps the stage dark).",
        "",
        f"Host dies without closing, all 24 LEDs lit: LEDs still on after the watchdog period: {crash}.",
        "",
        "Failures of the recovering run (an operation that raised; the host re-homed and went on):",
        "",
    ]
    lines += [
        f"- {n} x `{k}`" for k, n in sorted(robust["failures"].items(), key=lambda x: -x[1])
    ] or ["- none"]  # type: ignore[union-attr]
    gkeys = [k for k in g_on if k != "failures"]
    p = GRBL_PLAN
    lines += [
        "",
        "### GRBL dialect",
        "",
        f"The simulated GRBL 1.1h (`sim.grbl`) behind `rig.devices.grbl`, {args.commands} host "
        "operations per run: absolute moves (45%), positions, statuses, and moves during which, "
        "at a random moment, this host stops (`stop()`), a hold (`!`) or a soft reset (0x18) "
        "comes from outside, or a hard-limit alarm strikes. Link faults: per host line "
        f"{p.disconnect:.1%} unplug ({p.down_s} s, the board powers up again), {p.reboot:.1%} "
        f"power loss (within 0.5 s, often mid-move); per reply {p.late:.0%} late by "
        f"{p.late_s} s (past the 0.5 s deadline), latency {p.latency_s * 1000:.0f} ms + "
        f"{p.jitter_s * 1000:.0f} ms jitter; no byte corruption (G-code has no checksum: a "
        f"corrupted byte is another valid command, which no host can detect). Seed {args.seed}; "
        f"wall time of the run with retries: {t_grbl:.1f} s.",
        "",
        "| count | retries = 3 | retries = 0 |",
        "|---|---:|---:|",
    ]
    lines += [f"| {k} | {g_on[k]} | {g_off[k]} |" for k in gkeys]
    lines += [
        "",
        "*wrong positions reported*: a position or status reported as homed, or an angle the driver "
        "holds as established, that is not the table's physical angle (after a reset in motion "
        "the simulated table coasts on unseen, after a power loss GRBL's position restarts at 0); "
        "*desync replies*: an `ok`/`error` the driver could not match to a line it sent; *late "
        "replies matched*: replies that came after their command had timed out (matched to it, "
        "or discarded by a resynchronisation); *homings sent twice*: a homing cycle started within "
        "one host call on a board already homed since its last reset; *position lost reported*: "
        "operations that raised because the home was gone (the soak then homes, as a capture "
        "would).",
        "",
        "Failures of the run with retries:",
        "",
    ]
    lines += [
        f"- {n} x `{k}`"
        for k, n in sorted(g_on["failures"].items(), key=lambda x: -x[1])  # type: ignore[union-attr]
    ] or ["- none"]
    if multi:
        lines += ["", "### Both dialects over many seeds", "", *multi]
    lines += [
        "",
        "### Latency over a pty (rig dialect)",
        "",
        f"Real pyserial path, real clock, no faults; {args.latency_n} commands, "
        f"{args.stops} emergency stops at random times during moves of up to 300 deg at 720 deg/s:",
        "",
        "| measure | ms |",
        "|---|---:|",
    ]
    lines += [
        f"| {k.replace(' ms', '')} | {v:.3f} |" if k.endswith("ms") else f"| {k} | {v:.0f} |"
        for k, v in lat.items()
    ]
    lines += [
        "",
        f"Machine: {machine()}; load average {os.getloadavg()[0]:.1f} at the end. "
        "Command: `python bench/soak_devices.py "
        f"--commands {args.commands} --seed {args.seed} --seeds {args.seeds} --seed-commands "
        f"{args.seed_commands} --write-docs`.",
    ]
    table_text = "\n".join(lines)
    print(table_text)
    if args.write_docs:
        path = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"
        text = path.read_text(encoding="utf-8")
        head = "## Serial devices: fault soak and latency (issues 3, 16)\n"
        start = text.index(head) + len(head)
        nxt = text.find("\n## ", start)
        nxt = len(text) if nxt < 0 else nxt
        path.write_text(text[:start] + "\n" + table_text + "\n" + text[nxt:], encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
