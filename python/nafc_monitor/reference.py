"""Publish an external reference into a running session (`supervisor run --reference-service`).

An example of a process that drives the arm from outside, as a planner or a teleoperation
node would. It reads the session's samples to learn where the arm started, the rate and the
cycle the plant is at, and publishes `ReferencePoint`s a few cycles ahead of it on the
session's reference service: every joint moves by `amplitude` and back, `q0 + A (1 -
cos(2 pi t / T)) / 2`, starting at rest. The plant applies each point at its cycle, forwards
the reference in every sample (the controllers stay per joint) and records what it applied
in the run's references.csv, so `supervisor replay` reproduces the run.

The plant refuses (and counts, in its report) a point for a cycle it has run already, one
for another number of joints, one with a non-finite value, and one before a point it holds;
`--bad-points` sends one of the first three before the stream, to see that happen.

Ports are released at exit, on Ctrl-C, SIGTERM and SIGHUP too.
"""

import gc
import math
import os
import sys
import time
from typing import Optional, TextIO

from . import messages
from .messages import JOINTS, SAMPLE_FINAL, SAMPLE_INTERRUPTED
from .monitor import (
    MonitorError,
    _config,
    _drain,
    _iox2,
    _node,
    _open,
    _remove_half_made_segments,
    _Stop,
)


class _Move:
    """q0 + A (1 - cos(2 pi t / T)) / 2 for every joint, and its velocity, with t from the
    first point's cycle, so the move starts at rest where the arm is."""

    def __init__(self, q0, amplitude_rad: float, period_s: float) -> None:
        self.q0 = list(q0)
        self.amplitude = amplitude_rad
        self.w = 2.0 * math.pi / period_s
        self.start_cycle = None

    def point(self, cycle: int, rate_hz: float) -> messages.ReferencePoint:
        if self.start_cycle is None:
            self.start_cycle = cycle
        t = (cycle - self.start_cycle) / rate_hz
        q = [q0 + self.amplitude * (1.0 - math.cos(self.w * t)) / 2.0 for q0 in self.q0]
        qd = [self.amplitude * self.w / 2.0 * math.sin(self.w * t)] * JOINTS
        return point(cycle, q, qd)


def point(cycle: int, q, qd, joints: int = JOINTS) -> messages.ReferencePoint:
    """A ReferencePoint for `cycle` with desired positions `q` (rad) and velocities `qd` (rad/s)."""
    p = messages.ReferencePoint()
    p.from_cycle = cycle
    for j in range(JOINTS):
        p.q_desired_rad[j] = q[j]
        p.qd_desired_rad_s[j] = qd[j]
    p.joints = joints
    p.reserved = 0
    return p


def publish(
    session: str,
    amplitude_rad: float = 0.3,
    period_s: float = 4.0,
    lead_cycles: int = 20,
    every: int = 1,
    seconds: Optional[float] = None,
    wait_s: float = 10.0,
    bad_points: bool = False,
    out: TextIO = sys.stdout,
    domain: Optional[str] = None,
) -> int:
    """Publishes the move into `session` until it ends, `seconds` pass or a signal comes."""
    iox2 = _iox2()
    config = _config(iox2, domain)
    stop = _Stop()
    stop.install()
    node = state_svc = reference_svc = state_sub = publisher = None
    published = bad = 0
    first = last = None
    started = time.monotonic()
    try:
        _remove_half_made_segments(domain)
        node = _node(iox2, config, f"nafc-reference-{os.getpid()}")
        deadline = time.monotonic() + wait_s
        names = messages.service_names(session)
        state_svc = _open(iox2, node, names["state"], messages.PlantSample, deadline, stop)
        reference_svc = _open(
            iox2, node, names["reference"], messages.ReferencePoint, deadline, stop
        )
        state_sub = (
            state_svc.subscriber_builder()
            .buffer_size(state_svc.static_config.subscriber_max_buffer_size)
            .create()
        )
        publisher = reference_svc.publisher_builder().create()
        started = time.monotonic()
        print(f"publishing a reference into session {session} (pid {os.getpid()})",
              file=sys.stderr, flush=True)
        move = None
        rate_hz = None
        cycle = None
        next_cycle = None
        end = started + seconds if seconds is not None else float("inf")
        ended = False
        while not stop and not ended and time.monotonic() < end:
            for s in _drain(state_sub, messages.PlantSample):
                if move is None:
                    move = _Move(s.q_rad, amplitude_rad, period_s)
                if rate_hz is None and s.cycle > 0 and s.t_s > 0:
                    rate_hz = s.cycle / s.t_s
                cycle = s.cycle if cycle is None else max(cycle, s.cycle)
                if s.flags & (SAMPLE_FINAL | SAMPLE_INTERRUPTED):
                    ended = True
            if move is None or rate_hz is None or cycle is None:
                time.sleep(0.001)
                continue
            if next_cycle is None:
                next_cycle = cycle + lead_cycles
                if bad_points:
                    nan = float("nan")
                    for p in (
                        point(next_cycle, move.q0, [0.0] * JOINTS, joints=JOINTS + 1),
                        point(next_cycle, [nan] * JOINTS, [0.0] * JOINTS),
                        # The plant is at `cycle` (> 0, the rate is known) or past it.
                        point(cycle - 1, move.q0, [0.0] * JOINTS),
                    ):
                        publisher.send_copy(p)
                        bad += 1
            # Every `every`-th cycle up to `lead_cycles` ahead of the plant.
            while next_cycle <= cycle + lead_cycles:
                publisher.send_copy(move.point(next_cycle, rate_hz))
                published += 1
                first = next_cycle if first is None else first
                last = next_cycle
                next_cycle += every
            time.sleep(0.001)
    finally:
        for port in (publisher, state_sub):
            if port is not None:
                try:
                    port.delete()
                except Exception:  # noqa: BLE001 - best effort at exit
                    pass
        publisher = state_sub = None
        state_svc = reference_svc = None
        node = None  # noqa: F841 - dropping the last reference is the point
        gc.collect()
        stop.restore()
    span = "no point" if first is None else f"cycles {first}..{last}"
    print(
        f"published {published} reference points ({span}, every {every}, "
        f"{lead_cycles} cycles ahead) and {bad} bad ones into session {session} "
        f"in {time.monotonic() - started:.2f} s",
        file=out,
    )
    if stop:
        print(f"stopped by signal {stop.signal}", file=out)
    out.flush()
    return 0


def check_arguments(amplitude_rad: float, period_s: float, lead_cycles: int, every: int) -> None:
    """Raises MonitorError naming the first argument out of range."""
    if not math.isfinite(amplitude_rad) or abs(amplitude_rad) > math.pi:
        raise MonitorError(f"invalid --amplitude-rad = {amplitude_rad}: must be finite, at most pi")
    if not (math.isfinite(period_s) and period_s > 0):
        raise MonitorError(f"invalid --period-s = {period_s}: must be a finite number > 0")
    if lead_cycles < 1:
        raise MonitorError(f"invalid --lead-cycles = {lead_cycles}: must be at least 1")
    if every < 1:
        raise MonitorError(f"invalid --every = {every}: must be at least 1")
