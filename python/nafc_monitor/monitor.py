"""Attach to a running session read-only, and list sessions.

The monitor must never slow the control loop, so it

- only *opens* the services the plant created, asking for nothing beyond what they offer (no
  minimum buffer, history, publisher or subscriber counts), and never creates anything;
- adds one subscriber to `state` and one to `command` and nothing else: no listener on the
  event services, so the plant and controllers make no extra notify() system call for it;
- polls `receive()` with a short sleep between drains (no spinning on the machine's cores),
  copies each sample out and releases it at once (the service lends at most 2 per subscriber);
- runs under SCHED_BATCH at nice 10 by default (--priority), so its wake-ups never preempt
  plant or controllers and it takes only a small share of a busy CPU;
- releases its ports, services and node explicitly at exit, on Ctrl-C, SIGTERM and SIGHUP too.

With safe overflow on, a monitor that falls behind loses its own oldest samples; the plant
never waits for it. A SIGKILLed monitor leaves a dead node that the next iceoryx2 node
creation, or the supervisor at the session's end, removes.
"""

import csv as csvlib
import ctypes
import gc
import os
import re
import signal
import stat
import sys
import time
from typing import Optional, TextIO

from . import messages
from .messages import COMMAND_VOLTAGE, JOINTS, SAMPLE_FINAL, SAMPLE_INTERRUPTED

# Errors of `open()` that mean "the plant has not created it (yet)": retried until --wait.
_RETRY_OPEN = ("DoesNotExist", "HangsInCreation", "ServiceInCorruptedState")


class MonitorError(Exception):
    """A failure to attach or to read, with a message for the user."""


def _iox2():
    try:
        import iceoryx2
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise MonitorError(
            "the iceoryx2 Python bindings are missing: pip install iceoryx2==0.10.0"
        ) from e
    iceoryx2.set_log_level_from_env_or(iceoryx2.LogLevel.Error)
    return iceoryx2


_SHM_DIR = "/dev/shm"


def _write_only(path: str, uid: int) -> bool:
    try:
        st = os.lstat(path)
    except OSError:
        return False
    return stat.S_ISREG(st.st_mode) and st.st_uid == uid and not st.st_mode & stat.S_IRUSR


def _files_in_use(paths: set) -> set:
    """Which of `paths` some process holds open or has mapped (`/proc/PID/fd` and `maps`)."""
    used = set()
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        fd_dir = f"/proc/{pid}/fd"
        try:
            for fd in os.listdir(fd_dir):
                try:
                    target = os.readlink(f"{fd_dir}/{fd}")
                except OSError:
                    continue
                if target in paths:
                    used.add(target)
        except OSError:
            pass
        try:
            with open(f"/proc/{pid}/maps") as maps:
                for line in maps:
                    fields = line.split()
                    if len(fields) > 5 and fields[5] in paths:
                        used.add(fields[5])
        except OSError:
            pass
    return used


def _remove_half_made_segments(domain: Optional[str]) -> int:
    """Removes this user's iceoryx2 segments that their maker, killed, never finished.

    The same rule as the stack's own (`shared_types::services::remove_half_made_segments`),
    for the same reason: iceoryx2 0.10 waits forever on an empty write-only segment when it
    cleans up the dead node that used it, which making a node and listing services both do,
    so without this a monitor started first beside one would hang. A segment still write-only
    (iceoryx2's "not yet initialised") that no process holds open or mapped is one nobody will
    finish. Returns how many were removed.
    """
    prefix = messages.domain_prefix(domain)
    uid = os.geteuid()
    try:
        names = os.listdir(_SHM_DIR)
    except OSError:
        return 0
    half_made = {
        f"{_SHM_DIR}/{n}" for n in names if n.startswith(prefix) and _write_only(f"{_SHM_DIR}/{n}", uid)
    }
    if not half_made:
        return 0
    removed = 0
    for path in half_made - _files_in_use(half_made):
        # Checked again: one whose maker finished it meanwhile is readable now, and stays.
        if _write_only(path, uid):
            try:
                os.unlink(path)
                removed += 1
            except OSError:
                pass
    return removed


class _Stop:
    """Set by SIGINT, SIGTERM and SIGHUP; the loop checks it, so every port is released."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.signal: Optional[int] = None
        self._previous = {}

    def __bool__(self) -> bool:
        return self.signal is not None

    def _handle(self, signum, _frame) -> None:
        self.signal = signum

    def install(self) -> None:
        for s in self.SIGNALS:
            self._previous[s] = signal.signal(s, self._handle)

    def restore(self) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)
        self._previous.clear()


class _LagHistogram:
    """Receive time minus publish time, by 10 us bins up to 1 s; O(1) per sample."""

    BIN_NS = 10_000
    BINS = 100_000

    def __init__(self) -> None:
        self.counts = [0] * (self.BINS + 1)
        self.n = 0
        self.max_ns = 0

    def record(self, ns: int) -> None:
        if ns < 0:
            ns = 0
        self.counts[min(ns // self.BIN_NS, self.BINS)] += 1
        self.n += 1
        if ns > self.max_ns:
            self.max_ns = ns

    def quantile_ms(self, q: float) -> float:
        if self.n == 0:
            return float("nan")
        want = q * self.n
        seen = 0
        for i, c in enumerate(self.counts):
            seen += c
            if seen >= want:
                return (i + 1) * self.BIN_NS * 1e-6
        return self.max_ns * 1e-6


def _open(iox2, node, name: str, payload: type, deadline: float, stop: _Stop):
    """Opens an existing pub/sub service with no requirements, retrying until `deadline`."""
    sname = iox2.ServiceName.new(name)
    while True:
        try:
            return node.service_builder(sname).publish_subscribe(payload).open()
        except iox2.PublishSubscribeOpenError as e:
            reason = str(e)
            if reason == "IncompatibleTypes":
                raise MonitorError(
                    f"{name}: the service's payload is not this monitor's "
                    f"{payload.type_name()} (type name, size {ctypes.sizeof(payload)} B or "
                    "alignment differ): the wire contract changed, update "
                    "python/nafc_monitor/messages.py"
                ) from None
            if reason not in _RETRY_OPEN:
                raise MonitorError(f"open {name}: {reason}") from None
            if stop:
                raise MonitorError(f"stopped by signal {stop.signal} while waiting for {name}") from None
            if time.monotonic() >= deadline:
                raise MonitorError(
                    f"no service {name}: is session "
                    f"{name.split('/')[1]!r} running? (`nafc-monitor sessions` lists them)"
                ) from None
            time.sleep(0.05)


def _node(iox2, config, name: str):
    """An iceoryx2 node of this process named `name`, which leaves signals to Python."""
    return (
        iox2.NodeBuilder.new()
        .config(config)
        .name(iox2.NodeName.new(name))
        .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
        .create(iox2.ServiceType.Ipc)
    )


def _monotonic_ns() -> int:
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


class _View:
    """Latest values per joint, counters, and the rendering of the live view."""

    def __init__(self, session: str) -> None:
        self.session = session
        self.samples = 0
        self.first_cycle: Optional[int] = None
        self.last_cycle: Optional[int] = None
        self.lost = 0
        self.out_of_order = 0
        self.commands = 0
        self.other_commands = 0
        self.t_s = float("nan")
        self.flags = 0
        self.q = [float("nan")] * JOINTS
        self.qd = [float("nan")] * JOINTS
        self.ia = [float("nan")] * JOINTS
        self.v = [float("nan")] * JOINTS
        self.f_hat = [float("nan")] * JOINTS
        self.saturated = [0] * JOINTS
        self.cmd_cycle = [None] * JOINTS
        self.lag = _LagHistogram()
        self.window_lag_max_ns = 0
        self.last_lag_ns = 0
        self.drawn_lines = 0

    def on_sample(self, s, recv_ns: int) -> None:
        k = s.cycle
        if self.last_cycle is None:
            self.first_cycle = k
        elif k <= self.last_cycle:
            self.out_of_order += 1
        elif k > self.last_cycle + 1:
            self.lost += k - self.last_cycle - 1
        if self.last_cycle is None or k > self.last_cycle:
            self.last_cycle = k
        self.samples += 1
        self.t_s = s.t_s
        self.flags = s.flags
        self.q = list(s.q_rad)
        self.qd = list(s.qd_rad_s)
        self.ia = list(s.ia_a)
        lag = recv_ns - s.published_ns
        self.lag.record(lag)
        self.last_lag_ns = lag
        if lag > self.window_lag_max_ns:
            self.window_lag_max_ns = lag

    def on_command(self, c) -> None:
        if c.kind != COMMAND_VOLTAGE or c.joint >= JOINTS:
            self.other_commands += 1
            return
        self.commands += 1
        j = c.joint
        if self.cmd_cycle[j] is None or c.cycle >= self.cmd_cycle[j]:
            self.cmd_cycle[j] = c.cycle
            self.v[j] = c.voltage_v
            self.f_hat[j] = c.f_hat_v
            self.saturated[j] = c.saturated

    def lines(self, publishers: int, subscribers: int) -> list:
        state = "ended" if self.flags & SAMPLE_FINAL else (
            "interrupted" if self.flags & SAMPLE_INTERRUPTED else "running"
        )
        cycle = "-" if self.last_cycle is None else str(self.last_cycle)
        out = [
            f"nafc-monitor  session {self.session}  {state}  "
            f"(state service: {publishers} publisher, {subscribers} subscribers)",
            f"t = {self.t_s:.3f} s  cycle {cycle}  samples {self.samples}  "
            f"lost {self.lost}  commands {self.commands}  "
            f"lag {self.last_lag_ns * 1e-6:.2f} ms (max {self.window_lag_max_ns * 1e-6:.2f})",
            f"{'joint':>5} {'q rad':>12} {'qd rad/s':>12} {'Ia A':>12} "
            f"{'v V':>10} {'F^ V':>10} {'sat':>4} {'cmd cycle':>10}",
        ]
        for j in range(JOINTS):
            cc = "-" if self.cmd_cycle[j] is None else str(self.cmd_cycle[j])
            out.append(
                f"{j + 1:>5} {self.q[j]:>+12.6f} {self.qd[j]:>+12.6f} {self.ia[j]:>+12.6f} "
                f"{self.v[j]:>+10.4f} {self.f_hat[j]:>+10.4f} {self.saturated[j]:>4} {cc:>10}"
            )
        self.window_lag_max_ns = 0
        return out

    def draw(self, out: TextIO, tty: bool, publishers: int, subscribers: int) -> None:
        lines = self.lines(publishers, subscribers)
        if tty:
            # Back to the top of the previous view, then overwrite it line by line.
            up = f"\x1b[{self.drawn_lines}F" if self.drawn_lines else ""
            out.write(up + "".join(f"{line}\x1b[K\n" for line in lines))
        else:
            out.write("\n".join(lines) + "\n\n")
        out.flush()
        self.drawn_lines = len(lines)

    def summary(self, seconds: float) -> str:
        if self.samples == 0:
            window = "no samples"
        else:
            span = self.last_cycle - self.first_cycle + 1
            window = (
                f"{self.samples} samples of cycles {self.first_cycle}..{self.last_cycle} "
                f"({self.samples / span * 100:.1f} % of {span}; {self.lost} lost, "
                f"{self.out_of_order} out of order)"
            )
        return (
            f"attached {seconds:.2f} s to session {self.session}: {window}, "
            f"{self.commands} voltage commands"
            + (f" (+{self.other_commands} other)" if self.other_commands else "")
            + f"; sample lag p50 {self.lag.quantile_ms(0.5):.2f} ms, "
            f"p99 {self.lag.quantile_ms(0.99):.2f} ms, max {self.lag.max_ns * 1e-6:.2f} ms"
        )


class _Csv:
    """Every received sample and command, one row each, floats in shortest round-trip form
    (what `str` of a float gives), written with the standard library's csv module."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.file = open(path, "w", buffering=1 << 16, newline="")
        self.writer = csvlib.writer(self.file, lineterminator="\n")
        cols = ["record", "cycle", "recv_ns", "t_s"]
        for j in range(1, JOINTS + 1):
            cols += [f"q{j}_rad", f"qd{j}_rad_s", f"ia{j}_a"]
        self.command_cols = ["joint", "v_v", "f_hat_v", "saturated"]
        self.writer.writerow(cols + self.command_cols)
        self.empty_sample_tail = [""] * len(self.command_cols)
        self.empty_command_head = [""] * (1 + 3 * JOINTS)
        self.rows = 0

    def sample(self, s, recv_ns: int) -> None:
        q, qd, ia = s.q_rad, s.qd_rad_s, s.ia_a
        row = ["sample", s.cycle, recv_ns, s.t_s]
        for j in range(JOINTS):
            row += [q[j], qd[j], ia[j]]
        self.writer.writerow(row + self.empty_sample_tail)
        self.rows += 1

    def command(self, c, recv_ns: int) -> None:
        self.writer.writerow(
            ["command", c.cycle, recv_ns, *self.empty_command_head,
             c.joint + 1, c.voltage_v, c.f_hat_v, c.saturated]
        )
        self.rows += 1

    def flush(self) -> None:
        self.file.flush()

    def close(self) -> None:
        self.file.close()


#: --priority choices.
PRIORITIES = ("batch", "idle", "normal")


def _lower_priority(priority: str) -> str:
    """Makes this process yield to the control loop; returns what was granted.

    batch: SCHED_BATCH at nice 10. The scheduler never lets its wake-ups preempt a running
    plant or controller, yet on a busy machine it still gets a small share of a CPU, so its
    50 ms state buffer rarely overflows. idle: SCHED_IDLE, only CPU time nobody else wants;
    on a busy machine it may stall for tens of milliseconds and lose samples.
    """
    if priority == "normal":
        return "normal priority"
    policy, name = (
        (getattr(os, "SCHED_IDLE", None), "SCHED_IDLE")
        if priority == "idle"
        else (getattr(os, "SCHED_BATCH", None), "SCHED_BATCH")
    )
    granted = []
    if policy is not None:
        try:
            os.sched_setscheduler(0, policy, os.sched_param(0))
            granted.append(name)
        except OSError:
            pass
    if priority == "batch":
        try:
            os.nice(10)
            granted.append("nice 10")
        except OSError:
            pass
    return " ".join(granted) or "normal priority (could not lower it)"


def attach(
    session: str,
    seconds: Optional[float] = None,
    csv_path: Optional[str] = None,
    refresh_hz: float = 4.0,
    poll_ms: float = 1.0,
    wait_s: float = 10.0,
    priority: str = "batch",
    quiet: bool = False,
    out: TextIO = sys.stdout,
    domain: Optional[str] = None,
) -> int:
    """Follows `session` until `seconds` pass, the session ends or a signal comes; returns 0."""
    iox2 = _iox2()
    config = _config(iox2, domain)
    csv = _Csv(csv_path) if csv_path else None
    granted = _lower_priority(priority)
    stop = _Stop()
    stop.install()
    view = _View(session)
    tty = out.isatty() and not quiet
    node = state_svc = command_svc = state_sub = command_sub = None
    attached_at = time.monotonic()
    try:
        _remove_half_made_segments(domain)
        node = _node(iox2, config, f"nafc-monitor-{os.getpid()}")
        deadline = time.monotonic() + wait_s
        names = messages.service_names(session)
        state_svc = _open(iox2, node, names["state"], messages.PlantSample, deadline, stop)
        command_svc = _open(
            iox2, node, names["command"], messages.JointCommand, deadline, stop
        )
        # The buffers the services offer, and no history (the plant keeps none).
        state_sub = (
            state_svc.subscriber_builder()
            .buffer_size(state_svc.static_config.subscriber_max_buffer_size)
            .create()
        )
        command_sub = (
            command_svc.subscriber_builder()
            .buffer_size(command_svc.static_config.subscriber_max_buffer_size)
            .create()
        )
        attached_at = time.monotonic()
        print(
            f"attached to session {session} (pid {os.getpid()}, {granted}; state buffer "
            f"{state_sub.buffer_size}, command buffer {command_sub.buffer_size})",
            file=sys.stderr,
            flush=True,
        )
        _loop(state_svc, state_sub, command_sub, view, csv, stop, out, tty, quiet,
              attached_at, seconds, refresh_hz, poll_ms)
    finally:
        # Ports first, then services, then the node: every reference goes, so iceoryx2's
        # Drop runs now and removes this node's files, not at some later garbage collection.
        for port in (command_sub, state_sub):
            if port is not None:
                try:
                    port.delete()
                except Exception:  # noqa: BLE001 - best effort at exit
                    pass
        state_sub = command_sub = None
        state_svc = command_svc = None
        node = None  # noqa: F841 - dropping the last reference is the point
        gc.collect()
        stop.restore()
        if csv is not None:
            csv.close()
    ended = time.monotonic()
    print(view.summary(ended - attached_at), file=out)
    if csv is not None:
        print(f"csv: {csv.path} ({csv.rows} rows)", file=out)
    if stop:
        print(f"stopped by signal {stop.signal}", file=out)
    out.flush()
    return 0


def _drain(sub, payload_t):
    """Yields each payload waiting on `sub`, copied out, its sample released at once."""
    memmove = ctypes.memmove
    addressof = ctypes.addressof
    size = ctypes.sizeof(payload_t)
    while True:
        smp = sub.receive()
        if smp is None:
            return
        payload = payload_t()
        memmove(addressof(payload), smp.payload_ptr, size)
        smp.delete()
        yield payload


def _loop(state_svc, state_sub, command_sub, view, csv, stop, out, tty, quiet,
          attached_at, seconds, refresh_hz, poll_ms) -> None:
    """Drains both queues every `poll_ms` until the end; redraws and flushes the CSV."""
    poll_s = max(poll_ms, 0.0) * 1e-3
    refresh_s = 1.0 / refresh_hz if refresh_hz > 0 else float("inf")
    end = attached_at + seconds if seconds is not None else float("inf")
    next_draw = attached_at
    next_check = attached_at
    publishers = subscribers = 0
    ended = False
    while not stop:
        for s in _drain(state_sub, messages.PlantSample):
            recv_ns = _monotonic_ns()
            view.on_sample(s, recv_ns)
            if csv is not None:
                csv.sample(s, recv_ns)
            if s.flags & (SAMPLE_FINAL | SAMPLE_INTERRUPTED):
                ended = True
        for c in _drain(command_sub, messages.JointCommand):
            view.on_command(c)
            if csv is not None and c.kind == COMMAND_VOLTAGE:
                csv.command(c, _monotonic_ns())
        now = time.monotonic()
        if now >= next_check:
            dyn = state_svc.dynamic_config
            publishers, subscribers = dyn.number_of_publishers, dyn.number_of_subscribers
            del dyn
            next_check = now + 0.5
            if publishers == 0 and view.samples > 0:
                ended = True  # the plant is gone
        if now >= next_draw or ended or now >= end:
            if not quiet:
                view.draw(out, tty, publishers, subscribers)
            if csv is not None:
                csv.flush()
            next_draw = now + refresh_s
        if ended or now >= end:
            return
        time.sleep(poll_s)


def _private_dirs(domain: Optional[str]) -> None:
    """Makes the user's folder and `domain`'s iceoryx2 folder in it 0700, level by level, or
    refuses one that is a link, another user's or open to others (user_files::private_dir):
    iceoryx2 would otherwise make them with its own, looser modes, which the stack refuses."""
    path = messages.user_root()
    parts = messages.domain_folder(domain).split("/")
    for level in [None] + parts:
        if level is not None:
            path = os.path.join(path, level)
        try:
            os.mkdir(path, 0o700)
        except FileExistsError:
            pass
        except OSError as e:
            raise MonitorError(f"cannot use the stack's folder {path}: {e}") from e
        st = os.lstat(path)
        why = None
        if stat.S_ISLNK(st.st_mode):
            why = "is a symbolic link"
        elif not stat.S_ISDIR(st.st_mode):
            why = "is not a directory"
        elif st.st_uid != os.geteuid():
            why = f"belongs to uid {st.st_uid}, not to this user (uid {os.geteuid()})"
        elif st.st_mode & 0o077:
            why = f"is open to other users (mode {st.st_mode & 0o777:03o}, must be 700)"
        if why:
            raise MonitorError(
                f"refusing the stack's folder {path}: it {why}; remove it (or set XDG_RUNTIME_DIR to a folder of yours)"
            )


def _config(iox2, domain: Optional[str]):
    """iceoryx2's configuration of `domain`, as the stack builds it (services::domain_config):
    the defaults, with this user's prefix and root path for the domain, made or checked."""
    if domain is not None and not re.fullmatch(r"[A-Za-z0-9_-]{1,32}", domain):
        raise MonitorError(
            f"invalid --domain = {domain!r}: must be 1 to 32 ASCII letters, digits, '-' or '_'"
        )
    _private_dirs(domain)
    config = iox2.config.default()
    config.global_cfg.prefix = iox2.FileName.new(messages.domain_prefix(domain))
    config.global_cfg.root_path = iox2.Path.new(messages.domain_root(domain))
    return config


def sessions(out: TextIO = sys.stdout, domain: Optional[str] = None) -> int:
    """Lists the sessions whose services exist, from iceoryx2's service list; returns 0."""
    iox2 = _iox2()
    found = {}
    _remove_half_made_segments(domain)
    for details in iox2.Service.list(_config(iox2, domain), iox2.ServiceType.Ipc):
        name = details.name().to_string()
        parts = name.split("/")
        if len(parts) != 3 or parts[0] != messages.SERVICE_PREFIX:
            continue
        entry = found.setdefault(parts[1], {"services": [], "nodes": {}})
        entry["services"].append(parts[2])
        try:
            states = details.nodes()
        except Exception:  # noqa: BLE001 - a service going away while listed
            states = []
        for st in states:
            if isinstance(st, iox2.NodeState.Alive):
                view, alive = st[0], True
            elif isinstance(st, iox2.NodeState.Dead):
                view, alive = st[0], False
            else:
                continue
            key = str(view.id)
            label = "?"
            d = view.details
            if d is not None:
                label = f"{d.executable.to_string()}({d.process_id})"
            entry["nodes"][key] = (label, alive)
    if not found:
        print("no nafc_stack sessions", file=out)
        return 0
    print(f"{'SESSION':<14} {'STATE':<6} {'SERVICES':<40} NODES", file=out)
    for sid, entry in sorted(found.items()):
        nodes = entry["nodes"].values()
        alive = [label for label, a in nodes if a]
        dead = [label for label, a in nodes if not a]
        state = "live" if alive else "stale"
        labels = " ".join(sorted(alive)) + ("" if not dead else f"  dead: {' '.join(sorted(dead))}")
        print(f"{sid:<14} {state:<6} {' '.join(sorted(entry['services'])):<40} {labels}", file=out)
    return 0
