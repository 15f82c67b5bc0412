"""nafc-monitor: a read-only live view of a nafc-stack session over iceoryx2 shared memory.

The wire mirrors (`messages`) and their layout guard (`layout`) import nothing but ctypes, so
they can be checked without the iceoryx2 bindings; `monitor` and `cli` need them.
"""

__version__ = "0.1.0"
