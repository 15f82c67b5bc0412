"""Read a run's per-sample trace in either format the plant writes it in.

`trace.csv` (or its parts `trace-NNNNN.csv`) is plain CSV; `trace.zst` (or `trace-NNNNN.zst`,
`trace.format = "zstd"`) is the compressed binary trace of shared-types/src/trace_zst.rs:
the magic `NAFCTZ01`, the header's length (u32 LE) and the header (the CSV's column names
joined by commas), then blocks, each its compressed length (u32 LE) and one zstd frame of:
the row count n (u32 LE), then column after column the predictor order o (one byte) and n
zigzagged residuals as u64s, bytes transposed (every residual's byte 0, then byte 1, ...):
row r's residual is the finite difference of order min(o, r) of the column's f64 bits taken
as integers modulo 2^64.
tests/tests/python_monitor.rs checks this reader against the Rust one on a real run.

`nafc-monitor trace RUN_DIR --csv FILE` writes either as one CSV, for pandas and friends.
"""

import csv as csvlib
import os
import struct
from typing import Iterator, List, Tuple

#: The first bytes of a binary trace (trace_zst::MAGIC).
MAGIC = b"NAFCTZ01"
#: The highest predictor order (trace_zst::MAX_ORDER).
MAX_ORDER = 5
_MASK = (1 << 64) - 1


def _undo(residuals: List[int], order: int) -> List[float]:
    """A column's values from its zigzagged residuals (trace_zst::Differences::undo)."""
    previous: List[int] = []
    values = []
    for r, z in enumerate(residuals):
        o = min(order, r)
        d = [0] * (o + 1)
        d[o] = (z >> 1) ^ (-(z & 1) & _MASK)
        for j in range(o - 1, -1, -1):
            d[j] = (d[j + 1] + previous[j]) & _MASK
        previous = d
        values.append(struct.unpack("<d", struct.pack("<Q", d[0]))[0])
    return values


class TraceError(Exception):
    """A trace that cannot be read, with a message for the user."""


def trace_files(run_dir: str) -> List[str]:
    """The run's trace files in order (shared_types::run_dir::trace_files)."""
    for ext in ("csv", "zst"):
        whole = os.path.join(run_dir, f"trace.{ext}")
        if os.path.isfile(whole):
            return [whole]
        parts = []
        while os.path.isfile(p := os.path.join(run_dir, f"trace-{len(parts):05d}.{ext}")):
            parts.append(p)
        if parts:
            return parts
    return []


def _read_zst(path: str) -> Tuple[List[str], Iterator[List[float]]]:
    try:
        import zstandard
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise TraceError("reading a binary trace needs zstandard: pip install zstandard") from e
    f = open(path, "rb")
    try:
        if f.read(8) != MAGIC:
            raise ValueError("no magic")
        (n,) = struct.unpack("<I", f.read(4))
        names = f.read(n).decode("utf-8").split(",")
    except (ValueError, struct.error) as e:  # UnicodeDecodeError is a ValueError
        f.close()
        raise TraceError(f"{path}: not a binary trace of this version") from e
    columns = len(names)

    def rows() -> Iterator[List[float]]:
        dctx = zstandard.ZstdDecompressor()
        with f:
            while len(head := f.read(4)) == 4:
                (size,) = struct.unpack("<I", head)
                frame = f.read(size)
                if len(frame) < size:
                    return  # cut short: its writer was killed; the blocks before stand
                try:
                    raw = dctx.decompress(frame)
                    (rows_n,) = struct.unpack_from("<I", raw)
                except (zstandard.ZstdError, struct.error) as e:
                    raise TraceError(f"{path}: a block does not decode: {e}") from e
                body = memoryview(raw)[4:]
                width = 1 + rows_n * 8
                if len(body) != columns * width:
                    raise TraceError(f"{path}: a block is not whole rows of {columns} values")
                cols = []
                for c in range(columns):
                    col = body[c * width:(c + 1) * width]
                    order = col[0]
                    if not 1 <= order <= MAX_ORDER:
                        raise TraceError(f"{path}: column {c}: predictor order {order}")
                    planes = [col[1 + b * rows_n:1 + (b + 1) * rows_n] for b in range(8)]
                    residuals = [
                        sum(planes[b][r] << (8 * b) for b in range(8)) for r in range(rows_n)
                    ]
                    cols.append(_undo(residuals, order))
                for r in range(rows_n):
                    yield [cols[c][r] for c in range(columns)]

    return names, rows()


def _read_csv(path: str) -> Tuple[List[str], Iterator[List[float]]]:
    f = open(path, newline="")
    reader = csvlib.reader(f)
    names = next(reader, None)
    if names is None:
        f.close()
        raise TraceError(f"{path}: no header row")

    def rows() -> Iterator[List[float]]:
        with f:
            for row in reader:
                if row:
                    try:
                        yield [float(x) for x in row]
                    except ValueError as e:
                        raise TraceError(f"{path}:{reader.line_num}: {e}") from e

    return names, rows()


def read(run_dir: str) -> Tuple[List[str], Iterator[List[float]]]:
    """The column names and the rows (lists of floats) of the run's trace, part after part."""
    files = trace_files(run_dir)
    if not files:
        raise TraceError(f"{run_dir}: no trace.csv, trace.zst or parts of one")
    opened = [(_read_zst if p.endswith(".zst") else _read_csv)(p) for p in files[:1]]
    names = opened[0][0]

    def rows() -> Iterator[List[float]]:
        yield from opened[0][1]
        for p in files[1:]:
            part_names, part_rows = (_read_zst if p.endswith(".zst") else _read_csv)(p)
            if part_names != names:
                raise TraceError(f"{p}: its header is not that of the trace's first part")
            yield from part_rows

    return names, rows()


def to_csv(run_dir: str, out_path: str) -> int:
    """Writes the run's trace as one CSV (floats in Python's shortest round-trip form);
    returns the rows written."""
    names, rows = read(run_dir)
    n = 0
    with open(out_path, "w", newline="") as out:
        w = csvlib.writer(out, lineterminator="\n")
        w.writerow(names)
        for row in rows:
            w.writerow(row)
            n += 1
    return n
