"""Sizes, alignments and field offsets of the ctypes wire mirrors, for the layout guard.

`python -m nafc_monitor.layout` prints them as JSON; tests/tests/python_monitor.rs compares that
with `core::mem::{size_of, align_of, offset_of!}` of the Rust structs and fails on any
difference. Only ctypes is imported, so this runs without the iceoryx2 bindings.
"""

import ctypes
import json

from . import messages


#: ctypes scalars as Rust spells them (core::any::type_name).
_RUST_SCALARS = {
    ctypes.c_uint8: "u8",
    ctypes.c_uint16: "u16",
    ctypes.c_uint32: "u32",
    ctypes.c_uint64: "u64",
    ctypes.c_int8: "i8",
    ctypes.c_int16: "i16",
    ctypes.c_int32: "i32",
    ctypes.c_int64: "i64",
    ctypes.c_float: "f32",
    ctypes.c_double: "f64",
    ctypes.c_bool: "bool",
}


def rust_type(t: type) -> str:
    """The Rust spelling of a ctypes field type: `f64`, `[f64; 3]`, ..."""
    if issubclass(t, ctypes.Array):
        return f"[{rust_type(t._type_)}; {t._length_}]"
    for c, name in _RUST_SCALARS.items():
        if t is c:
            return name
    raise TypeError(f"no Rust spelling for ctypes type {t!r}")


def describe(struct: type) -> dict:
    """Type name, size, alignment and name, Rust type, offset and size of every field, in order."""
    return {
        "type_name": struct.type_name(),
        "size": ctypes.sizeof(struct),
        "align": ctypes.alignment(struct),
        "fields": [
            {
                "name": name,
                "type": rust_type(ctype),
                "offset": getattr(struct, name).offset,
                "size": getattr(struct, name).size,
            }
            for name, ctype, *_ in struct._fields_
        ],
    }


#: Layout of every mirrored wire type, by its Rust name.
LAYOUT = {name: describe(t) for name, t in messages.WIRE_TYPES.items()}

#: The contract's constants as the mirrors use them.
CONSTANTS = {
    "JOINTS": messages.JOINTS,
    "ADAPTIVE_PARAMETERS": messages.ADAPTIVE_PARAMETERS,
    "SAMPLE_FINAL": messages.SAMPLE_FINAL,
    "SAMPLE_INTERRUPTED": messages.SAMPLE_INTERRUPTED,
    "SAMPLE_LATE": messages.SAMPLE_LATE,
    "SAMPLE_RECOVERING": messages.SAMPLE_RECOVERING,
    "SAMPLE_REFERENCE": messages.SAMPLE_REFERENCE,
    "COMMAND_VOLTAGE": messages.COMMAND_VOLTAGE,
    "COMMAND_READY": messages.COMMAND_READY,
    "COMMAND_REJOIN": messages.COMMAND_REJOIN,
    "SERVICE_PREFIX": messages.SERVICE_PREFIX,
}


def as_json(session: str = "abc123") -> str:
    """Everything the guard compares, as one JSON document."""
    return json.dumps(
        {"types": LAYOUT, "constants": CONSTANTS, "services": messages.service_names(session)},
        indent=2,
    )


if __name__ == "__main__":
    print(as_json())
