"""ctypes mirrors of the stack's wire contract (shared-types/src/messages.rs, services.rs).

Field order, types and names follow the Rust `#[repr(C)]` structs exactly; iceoryx2 checks only
the type name, size and alignment when a service is opened, never the fields, so
tests/tests/python_monitor.rs compares every offset and size below with the Rust layout.
Change both sides together.
"""

import ctypes
import os
from typing import Optional

#: Number of joints of the arm (shared_types::JOINTS).
JOINTS = 3
#: NAFC adaptive parameters per command (messages::ADAPTIVE_PARAMETERS).
ADAPTIVE_PARAMETERS = 9

#: PlantSample.flags: the final state at t_N; no command is wanted.
SAMPLE_FINAL = 1
#: PlantSample.flags: the session was interrupted.
SAMPLE_INTERRUPTED = 2
#: PlantSample.flags: published after its deadline; no command is wanted for it.
SAMPLE_LATE = 4
#: PlantSample.flags: the arm is recovering from an outage (a watchdog tripped, or cleared
#: less than plant.recovery_s ago).
SAMPLE_RECOVERING = 64
#: PlantSample.flags: the sample carries the external reference the controllers track
#: (q_desired_rad, qd_desired_rad_s).
SAMPLE_REFERENCE = 128

#: JointCommand.kind: a voltage for `cycle` (messages::CommandKind::Voltage).
COMMAND_VOLTAGE = 0
#: JointCommand.kind: the controller of `joint` is connected (CommandKind::Ready).
COMMAND_READY = 1
#: JointCommand.kind: a restarted controller of `joint` asks to resume (CommandKind::Rejoin).
COMMAND_REJOIN = 2

#: Prefix of every service name of the stack (services::SERVICE_PREFIX).
SERVICE_PREFIX = "nafc_stack"


class PlantSample(ctypes.Structure):
    """The sampled plant state at t_k, published by plant-proc once per cycle."""

    _fields_ = [
        ("cycle", ctypes.c_uint64),  # cycle index k
        ("t_s", ctypes.c_double),  # t_k = k / rate (s)
        ("q_rad", ctypes.c_double * JOINTS),  # joint positions q (rad)
        ("qd_rad_s", ctypes.c_double * JOINTS),  # joint velocities qd (rad/s)
        ("ia_a", ctypes.c_double * JOINTS),  # armature currents Ia (A)
        ("published_ns", ctypes.c_uint64),  # CLOCK_MONOTONIC at publish (ns)
        ("flags", ctypes.c_uint32),  # SAMPLE_* bits
        ("joints", ctypes.c_uint32),  # joints whose command the plant expects
        ("deadline_misses", ctypes.c_uint64),  # cycles with a missed command so far
        ("round_trip_ns", ctypes.c_uint64),  # the previous cycle's round trip, 0 if unanswered (ns)
        ("q_desired_rad", ctypes.c_double * JOINTS),  # with SAMPLE_REFERENCE: q_d in force (rad)
        ("qd_desired_rad_s", ctypes.c_double * JOINTS),  # with SAMPLE_REFERENCE: qd_d (rad/s)
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name, as Rust's #[type_name(..)] on the struct."""
        return "nafc_stack::PlantSample"


class JointCommand(ctypes.Structure):
    """One joint's answer to a sample, published by controller-proc."""

    _fields_ = [
        ("cycle", ctypes.c_uint64),  # the cycle k of the sample this answers
        ("joint", ctypes.c_uint32),  # 0-based joint index
        ("kind", ctypes.c_uint32),  # COMMAND_* value
        ("voltage_v", ctypes.c_double),  # applied voltage v = sat(u) (V)
        ("f_hat_v", ctypes.c_double),  # uncertainty estimate F^ (V)
        ("compute_ns", ctypes.c_uint64),  # controller compute time (ns)
        ("saturated", ctypes.c_uint32),  # 1 if v saturated at +/-u_max
        ("pid", ctypes.c_uint32),  # process id of the sender
        ("adaptive_parameters", ctypes.c_double * ADAPTIVE_PARAMETERS),  # NAFC p^ (V)
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name, as Rust's #[type_name(..)] on the struct."""
        return "nafc_stack::JointCommand"


class ReferencePoint(ctypes.Structure):
    """A point of an external reference: the desired state from cycle `from_cycle` on."""

    _fields_ = [
        ("from_cycle", ctypes.c_uint64),  # the first cycle k it applies to
        ("q_desired_rad", ctypes.c_double * JOINTS),  # desired positions q_d (rad)
        ("qd_desired_rad_s", ctypes.c_double * JOINTS),  # desired velocities qd_d (rad/s)
        ("joints", ctypes.c_uint32),  # the joints meant: JOINTS, or the plant refuses it
        ("reserved", ctypes.c_uint32),  # 0
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name, as Rust's #[type_name(..)] on the struct."""
        return "nafc_stack::ReferencePoint"


#: The mirrored wire types, by their Rust names.
WIRE_TYPES = {
    "PlantSample": PlantSample,
    "JointCommand": JointCommand,
    "ReferencePoint": ReferencePoint,
}


#: The folder of the user's folder that holds iceoryx2's root paths (services::IOX2_FOLDER).
IOX2_FOLDER = "iox2"


def user_root() -> str:
    """The stack's folder of this user (shared_types::user_files::user_root):
    `$XDG_RUNTIME_DIR/nafc_stack` when that is an absolute path, else `/tmp/nafc_stack-<euid>`."""
    xdg = os.environ.get("XDG_RUNTIME_DIR", "")
    if xdg.startswith("/"):
        return os.path.join(xdg, "nafc_stack")
    return f"/tmp/nafc_stack-{os.geteuid()}"


def domain_folder(domain: Optional[str]) -> str:
    """`domain`'s iceoryx2 folder within the user's folder (services::domain_folder)."""
    return IOX2_FOLDER if domain is None else f"{IOX2_FOLDER}/domains/{domain}"


def domain_prefix(domain: Optional[str]) -> str:
    """iceoryx2's file prefix of `domain` for this user (services::domain_prefix)."""
    uid = os.geteuid()
    return f"iox2_u{uid}_" if domain is None else f"iox2_u{uid}_{domain}_"


def domain_root(domain: Optional[str]) -> str:
    """iceoryx2's root path of `domain` (services::domain_config)."""
    return f"{user_root()}/{domain_folder(domain)}/"


def service_names(session: str) -> dict:
    """The session's service names by the Rust ServiceNames method that makes each:
    pub/sub of PlantSample (state) and JointCommand (command), the events that a sample or a
    command was published, and pub/sub of ReferencePoint (reference; only a session run with
    `--reference-service` has it)."""
    return {
        what: f"{SERVICE_PREFIX}/{session}/{what}"
        for what in ("state", "command", "state_event", "command_event", "reference")
    }
