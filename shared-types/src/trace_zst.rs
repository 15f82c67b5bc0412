//! The compressed binary trace (`trace.format = "zstd"`, [`crate::run_dir::TRACE_ZST_FILE`]):
//! the rows of the CSV trace, every value kept to the bit, at a quarter of its size and
//! without formatting a number, for sessions that run for hours.
//!
//! A file is [`MAGIC`], the header's length (u32 LE) and the header (the CSV trace's column
//! names joined by commas), then blocks of at most [`BLOCK_ROWS`] rows, each its compressed
//! length (u32 LE) and one zstd frame. A frame holds the block's row count (u32 LE), then
//! column after column the rows' values as f64 bits, each XORed with the row before it in the
//! block (the first with 0), bytes transposed (every value's byte 0, then every byte 1, ...):
//! neighbouring samples share their sign, exponent and high mantissa, so the transposed XORs
//! are long runs of zeros. Measured on a 5 s trace at 10 kHz (50,001 rows of 58 values): CSV
//! 52.1 MB, its zstd 23.2 MB, the raw f64s 23.2 MB, their zstd 19.1 MB, this 12.1 MB.
//!
//! Blocks are independent, so a plant killed mid-write leaves every block before the cut
//! readable, as a CSV trace keeps its whole rows.

use std::io::{Read, Write};

/// The first bytes of a binary trace (format version 1).
pub const MAGIC: [u8; 8] = *b"NAFCTZ01";

/// The most rows a block holds.
pub const BLOCK_ROWS: usize = 4096;

/// zstd's level: 1-3 differ by 6 % in size here, and 3 costs the writer 15 ms per 50,000 rows.
const LEVEL: i32 = 3;

/// The longest header a reader accepts (the trace's is about 700 bytes).
const MAX_HEADER_BYTES: usize = 1 << 16;

/// The most columns a reader accepts (the trace has 58), which bounds a block's size.
const MAX_COLUMNS: usize = 1024;

/// Bytes a block of `columns` values per row decompresses to at the most.
fn block_bytes(columns: usize) -> usize {
    4 + BLOCK_ROWS * columns * 8
}

/// Why a binary trace cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ZstTraceError {
    /// The file could not be read.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// It does not begin as a binary trace of this version.
    #[error("not a binary trace of this version (it does not begin with {:?})", std::str::from_utf8(&MAGIC).unwrap_or(""))]
    NotATrace,
    /// A block does not decode to whole rows of the header's columns.
    #[error("block {block}: {why}")]
    Corrupt {
        /// 0-based block.
        block: u64,
        /// What is wrong.
        why: String,
    },
}

/// The bytes a file (or a part of a split one) begins with, for columns `names`.
pub fn file_header(names: &[String]) -> Vec<u8> {
    let text = names.join(",");
    let mut out = Vec::with_capacity(MAGIC.len() + 4 + text.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(text.as_bytes());
    out
}

/// Writes blocks of rows to a sink that already holds [`file_header`]. Everything it needs is
/// allocated when it is made, so writing rows allocates nothing.
pub struct ZstTraceWriter {
    columns: usize,
    rows: usize,
    /// Column-major: value (row r, column c) at c * BLOCK_ROWS + r.
    values: Box<[u64]>,
    raw: Vec<u8>,
    compressed: Vec<u8>,
    compressor: zstd::bulk::Compressor<'static>,
}

impl ZstTraceWriter {
    /// A writer of rows of `columns` values.
    pub fn new(columns: usize) -> std::io::Result<Self> {
        let raw_bytes = block_bytes(columns);
        Ok(Self {
            columns,
            rows: 0,
            values: vec![0; BLOCK_ROWS * columns].into_boxed_slice(),
            raw: Vec::with_capacity(raw_bytes),
            compressed: Vec::with_capacity(4 + zstd::zstd_safe::compress_bound(raw_bytes)),
            compressor: zstd::bulk::Compressor::new(LEVEL)?,
        })
    }

    /// Rows waiting for the next block.
    pub fn pending_rows(&self) -> usize {
        self.rows
    }

    /// Adds a row (its first `columns` values); a full block is written to `sink`. Returns
    /// the bytes written.
    pub fn push(&mut self, row: &[f64], sink: &mut impl Write) -> std::io::Result<usize> {
        for (c, v) in row.iter().take(self.columns).enumerate() {
            self.values[c * BLOCK_ROWS + self.rows] = v.to_bits();
        }
        self.rows += 1;
        if self.rows == BLOCK_ROWS {
            self.flush(sink)
        } else {
            Ok(0)
        }
    }

    /// Writes the rows so far as a block (none: nothing); returns the bytes written.
    pub fn flush(&mut self, sink: &mut impl Write) -> std::io::Result<usize> {
        let n = self.rows;
        if n == 0 {
            return Ok(0);
        }
        self.raw.clear();
        self.raw.extend_from_slice(&(n as u32).to_le_bytes());
        for c in 0..self.columns {
            let column = &self.values[c * BLOCK_ROWS..c * BLOCK_ROWS + n];
            for byte in 0..8 {
                let mut previous = 0u64;
                for &bits in column {
                    self.raw.push(((bits ^ previous) >> (8 * byte)) as u8);
                    previous = bits;
                }
            }
        }
        self.compressed.clear();
        self.compressed.extend_from_slice(&[0; 4]);
        let mut frame = std::mem::take(&mut self.compressed);
        let len = {
            // The frame goes after the length's four bytes, within the capacity made for it.
            let mut tail = WriteAfter(&mut frame);
            self.compressor.compress_to_buffer(&self.raw, &mut tail)?
        };
        frame[..4].copy_from_slice(&(len as u32).to_le_bytes());
        let result = sink.write_all(&frame).map(|_| frame.len());
        self.compressed = frame;
        self.rows = 0;
        result
    }
}

/// A `zstd` output buffer that appends to a Vec within its capacity.
struct WriteAfter<'a>(&'a mut Vec<u8>);

// SAFETY: `as_mut_ptr` points at the Vec's spare capacity, `capacity` is its size, and
// `filled` sets the length only over bytes zstd wrote there.
unsafe impl zstd::zstd_safe::WriteBuf for WriteAfter<'_> {
    fn as_slice(&self) -> &[u8] {
        &self.0[4..]
    }
    fn capacity(&self) -> usize {
        self.0.capacity() - 4
    }
    fn as_mut_ptr(&mut self) -> *mut u8 {
        // SAFETY: 4 <= len <= capacity: the pointer stays within the allocation.
        unsafe { self.0.as_mut_ptr().add(4) }
    }
    unsafe fn filled_until(&mut self, n: usize) {
        // SAFETY: the caller wrote n bytes from as_mut_ptr, within capacity.
        unsafe { self.0.set_len(4 + n) }
    }
}

/// Reads a binary trace row by row.
pub struct ZstTraceReader<R: Read> {
    input: R,
    names: Vec<String>,
    decompressor: zstd::bulk::Decompressor<'static>,
    /// The current block's frame, as read.
    frame: Vec<u8>,
    /// The current block, column-major as written.
    block: Vec<f64>,
    rows: usize,
    next: usize,
    blocks: u64,
    cut: bool,
}

impl<R: Read> ZstTraceReader<R> {
    /// Reads the file's magic and header.
    pub fn open(mut input: R) -> Result<Self, ZstTraceError> {
        let mut magic = [0u8; 8];
        if read_full(&mut input, &mut magic)? != magic.len() || magic != MAGIC {
            return Err(ZstTraceError::NotATrace);
        }
        let mut len = [0u8; 4];
        if read_full(&mut input, &mut len)? != 4 {
            return Err(ZstTraceError::NotATrace);
        }
        let len = u32::from_le_bytes(len) as usize;
        if len > MAX_HEADER_BYTES {
            return Err(ZstTraceError::NotATrace);
        }
        let mut text = vec![0u8; len];
        if read_full(&mut input, &mut text)? != len {
            return Err(ZstTraceError::NotATrace);
        }
        let text = String::from_utf8(text).map_err(|_| ZstTraceError::NotATrace)?;
        let names: Vec<String> = text.split(',').map(str::to_string).collect();
        if names.len() > MAX_COLUMNS {
            return Err(ZstTraceError::NotATrace);
        }
        Ok(Self {
            input,
            names,
            decompressor: zstd::bulk::Decompressor::new()?,
            frame: Vec::new(),
            block: Vec::new(),
            rows: 0,
            next: 0,
            blocks: 0,
            cut: false,
        })
    }

    /// The column names.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Whether the file ended in a block cut short (its writer was killed), left out.
    pub fn cut(&self) -> bool {
        self.cut
    }

    /// The next row into `out` (one value per column); false at the end.
    pub fn next_row(&mut self, out: &mut Vec<f64>) -> Result<bool, ZstTraceError> {
        if self.next == self.rows && !self.next_block()? {
            return Ok(false);
        }
        out.clear();
        out.extend((0..self.names.len()).map(|c| self.block[c * self.rows + self.next]));
        self.next += 1;
        Ok(true)
    }

    fn next_block(&mut self) -> Result<bool, ZstTraceError> {
        loop {
            let mut len = [0u8; 4];
            match read_full(&mut self.input, &mut len)? {
                0 => return Ok(false),
                4 => {}
                _ => {
                    self.cut = true;
                    return Ok(false);
                }
            }
            let len = u32::from_le_bytes(len) as usize;
            let block = self.blocks;
            self.blocks += 1;
            let corrupt = |why: String| ZstTraceError::Corrupt { block, why };
            let columns = self.names.len();
            // A length no block of these columns compresses to is no block: not read at all.
            let longest = zstd::zstd_safe::compress_bound(block_bytes(columns));
            if len > longest {
                return Err(corrupt(format!(
                    "{len} bytes, more than a block of {columns} columns can take ({longest})"
                )));
            }
            self.frame.resize(len, 0);
            if read_full(&mut self.input, &mut self.frame)? != len {
                self.cut = true;
                return Ok(false);
            }
            let raw = self
                .decompressor
                .decompress(&self.frame, block_bytes(columns))
                .map_err(|e| corrupt(format!("zstd: {e}")))?;
            let n = raw
                .get(..4)
                .map_or(0, |b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize);
            if raw.len() < 4 || n > BLOCK_ROWS || raw.len() != 4 + n * columns * 8 {
                return Err(corrupt(format!(
                    "{} bytes are not whole rows of {columns} values",
                    raw.len()
                )));
            }
            if n == 0 {
                continue;
            }
            self.block.clear();
            self.block.resize(n * columns, 0.0);
            let bytes = &raw[4..];
            for c in 0..columns {
                let column = &bytes[c * n * 8..(c + 1) * n * 8];
                let mut previous = 0u64;
                for r in 0..n {
                    let mut xor = 0u64;
                    for byte in 0..8 {
                        xor |= u64::from(column[byte * n + r]) << (8 * byte);
                    }
                    previous ^= xor;
                    self.block[c * n + r] = f64::from_bits(previous);
                }
            }
            self.rows = n;
            self.next = 0;
            return Ok(true);
        }
    }
}

/// Reads until `buf` is full or the input ends; the bytes read.
fn read_full(input: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match input.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("c{i}")).collect()
    }

    fn rows(n: usize) -> Vec<Vec<f64>> {
        (0..n)
            .map(|k| {
                let t = k as f64 * 1e-4;
                vec![
                    t,
                    t.sin(),
                    -f64::MIN_POSITIVE / 8.0,
                    f64::NAN,
                    (k % 2) as f64,
                ]
            })
            .collect()
    }

    fn write(rows: &[Vec<f64>], flush_every: usize) -> Vec<u8> {
        let mut file = file_header(&names(5));
        let mut w = ZstTraceWriter::new(5).expect("writer");
        for (k, r) in rows.iter().enumerate() {
            w.push(r, &mut file).expect("push");
            if (k + 1) % flush_every == 0 {
                w.flush(&mut file).expect("flush");
            }
        }
        w.flush(&mut file).expect("flush");
        file
    }

    fn read(bytes: &[u8]) -> (Vec<Vec<f64>>, bool) {
        let mut r = ZstTraceReader::open(bytes).expect("open");
        assert_eq!(r.names(), names(5));
        let mut out = Vec::new();
        let mut row = Vec::new();
        while r.next_row(&mut row).expect("row") {
            out.push(row.clone());
        }
        (out, r.cut())
    }

    fn bits(rows: &[Vec<f64>]) -> Vec<Vec<u64>> {
        rows.iter()
            .map(|r| r.iter().map(|v| v.to_bits()).collect())
            .collect()
    }

    #[test]
    fn rows_read_back_to_the_bit_across_blocks() {
        let written = rows(2 * BLOCK_ROWS + 17);
        for flush_every in [usize::MAX, 1000, 1] {
            let (back, cut) = read(&write(&written, flush_every));
            assert!(!cut);
            assert_eq!(bits(&back), bits(&written), "flushed every {flush_every}");
        }
    }

    #[test]
    fn a_file_cut_mid_block_keeps_the_blocks_before() {
        let written = rows(300);
        let file = write(&written, 100);
        let (back, cut) = read(&file[..file.len() - 5]);
        assert!(cut);
        assert_eq!(bits(&back), bits(&written[..200]));
        assert!(matches!(
            ZstTraceReader::open(&b"trace.csv"[..]),
            Err(ZstTraceError::NotATrace)
        ));
        // A block length no block can have is refused before anything is read for it.
        let mut forged = file_header(&names(5));
        forged.extend_from_slice(&u32::MAX.to_le_bytes());
        let mut r = ZstTraceReader::open(&forged[..]).expect("open");
        assert!(matches!(
            r.next_row(&mut Vec::new()),
            Err(ZstTraceError::Corrupt { block: 0, .. })
        ));
    }
}
