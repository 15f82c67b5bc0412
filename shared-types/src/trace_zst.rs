//! The compressed binary trace (`trace.format = "zstd"`, [`crate::run_dir::TRACE_ZST_FILE`]):
//! the rows of the CSV trace, every value kept to the bit, at about a fifteenth of its size
//! and without formatting a number, for sessions that run for hours.
//!
//! A file is [`MAGIC`], the header's length (u32 LE) and the header (the CSV trace's column
//! names joined by commas), then blocks of at most [`BLOCK_ROWS`] rows, each its compressed
//! length (u32 LE) and one zstd frame. A frame holds the block's row count n (u32 LE), then
//! column after column: the column's predictor order o (one byte, 1 to [`MAX_ORDER`]) and n
//! residuals as u64s, their bytes transposed (every residual's byte 0, then every byte 1, ...).
//! Row r's residual is the finite difference of order min(o, r) of the column's f64 bits as
//! integers (wrapping), zigzag-coded: the error of predicting the value by the polynomial
//! through the rows before it. The samples of a 1-10 kHz loop are smooth, and for floats of
//! one sign and exponent the bits are monotone in the value, so the residuals are small
//! integers whose high bytes are runs of zeros. The writer picks each column's order per
//! block as the one whose residuals have the fewest significant bits.
//!
//! Measured on a 5 s lockstep trace at 10 kHz (50,001 rows of 58 values): CSV 52.1 MB, its zstd 23.2 MB, the raw f64s 23.2 MB, their zstd
//! 19.1 MB, each value XORed with the one before 12.1 MB, the differences of order 1, 2, 3, 4
//! for every column 8.7, 5.6, 3.9, 3.3 MB, the order chosen per column and block 3.1 MB.
//!
//! Blocks are independent, so a plant killed mid-write leaves every block before the cut
//! readable, as a CSV trace keeps its whole rows.

use std::io::{Read, Write};

/// The first bytes of a binary trace (format version 1).
pub const MAGIC: [u8; 8] = *b"NAFCTZ01";

/// The highest predictor order: on the 10 kHz trace, order 5 was the best for a fifth of
/// the columns and blocks, and no fixed order beat order 4.
pub const MAX_ORDER: usize = 5;

/// The most rows a block holds.
pub const BLOCK_ROWS: usize = 4096;

/// zstd's level: 1-3 differ by 6 % in size here, and 3 costs the writer 15 ms per 50,000 rows.
const LEVEL: i32 = 3;

/// The longest header a reader accepts (the trace's is about 700 bytes).
const MAX_HEADER_BYTES: usize = 1 << 16;

/// The most columns a reader accepts (the trace has 58), which bounds a block's size.
const MAX_COLUMNS: usize = 1024;

/// Bytes a block of `rows` rows of `columns` values decompresses to.
fn block_bytes_of(rows: usize, columns: usize) -> usize {
    4 + columns * (1 + rows * 8)
}

/// Bytes a block of `columns` values per row decompresses to at the most.
fn block_bytes(columns: usize) -> usize {
    block_bytes_of(BLOCK_ROWS, columns)
}

/// Zigzag: small negative and positive differences both become small integers.
fn zigzag(d: u64) -> u64 {
    (d << 1) ^ (((d as i64) >> 63) as u64)
}

/// The inverse of [`zigzag`].
fn unzigzag(z: u64) -> u64 {
    (z >> 1) ^ (z & 1).wrapping_neg()
}

/// The finite differences of orders 0..=[`MAX_ORDER`] of a column, row after row: order j of
/// row r is defined for j <= r.
#[derive(Default)]
struct Differences {
    /// Row r-1's differences.
    previous: [u64; MAX_ORDER + 1],
    row: usize,
}

impl Differences {
    /// Row r's differences from its bits (orders above r left 0).
    fn next(&mut self, bits: u64) -> [u64; MAX_ORDER + 1] {
        let mut d = [0u64; MAX_ORDER + 1];
        d[0] = bits;
        for j in 1..=self.row.min(MAX_ORDER) {
            d[j] = d[j - 1].wrapping_sub(self.previous[j - 1]);
        }
        self.previous = d;
        self.row += 1;
        d
    }

    /// Row r's bits from its difference of order o (o = min(order, r)), the inverse of
    /// [`Differences::next`].
    fn undo(&mut self, residual: u64, order: usize) -> u64 {
        let o = order.min(self.row);
        let mut d = [0u64; MAX_ORDER + 1];
        d[o] = residual;
        for j in (0..o).rev() {
            d[j] = d[j + 1].wrapping_add(self.previous[j]);
        }
        self.previous = d;
        self.row += 1;
        d[0]
    }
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
    /// One column's zigzagged residuals: order o (1-based) of row r at (o - 1) * BLOCK_ROWS + r.
    residuals: Box<[u64]>,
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
            residuals: vec![0; BLOCK_ROWS * MAX_ORDER].into_boxed_slice(),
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
            let mut differences = Differences::default();
            let mut significant_bits = [0u64; MAX_ORDER];
            for (r, &bits) in column.iter().enumerate() {
                let d = differences.next(bits);
                for o in 1..=MAX_ORDER {
                    let z = zigzag(d[o.min(r)]);
                    self.residuals[(o - 1) * BLOCK_ROWS + r] = z;
                    significant_bits[o - 1] += u64::from(64 - z.leading_zeros());
                }
            }
            // The first order of the fewest bits (min_by_key keeps the first of equals).
            let order = (1..=MAX_ORDER)
                .min_by_key(|o| significant_bits[o - 1])
                .unwrap_or(1);
            self.raw.push(order as u8);
            let chosen = &self.residuals[(order - 1) * BLOCK_ROWS..(order - 1) * BLOCK_ROWS + n];
            for byte in 0..8 {
                self.raw
                    .extend(chosen.iter().map(|z| (z >> (8 * byte)) as u8));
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
            if raw.len() < 4 || n > BLOCK_ROWS || raw.len() != block_bytes_of(n, columns) {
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
                let column = &bytes[c * (1 + n * 8)..(c + 1) * (1 + n * 8)];
                let order = usize::from(column[0]);
                if !(1..=MAX_ORDER).contains(&order) {
                    return Err(corrupt(format!(
                        "column {c}: predictor order {order}, not 1 to {MAX_ORDER}"
                    )));
                }
                let planes = &column[1..];
                let mut differences = Differences::default();
                for r in 0..n {
                    let mut z = 0u64;
                    for byte in 0..8 {
                        z |= u64::from(planes[byte * n + r]) << (8 * byte);
                    }
                    let bits = differences.undo(unzigzag(z), order);
                    self.block[c * n + r] = f64::from_bits(bits);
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

    const COLUMNS: usize = 7;

    fn names(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("c{i}")).collect()
    }

    fn rows(n: usize) -> Vec<Vec<f64>> {
        (0..n)
            .map(|k| {
                let t = k as f64 * 1e-4;
                // Bits that no polynomial predicts (a 64-bit LCG).
                let noise = (k as u64)
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                vec![
                    t,
                    t.sin(),
                    -f64::MIN_POSITIVE / 8.0,
                    f64::NAN,
                    (k % 2) as f64,
                    // Crosses zero (the sign bit flips) and spans exponents.
                    (t * 50.0).cos() * 1e300,
                    f64::from_bits(noise),
                ]
            })
            .collect()
    }

    fn write(rows: &[Vec<f64>], flush_every: usize) -> Vec<u8> {
        let mut file = file_header(&names(COLUMNS));
        let mut w = ZstTraceWriter::new(COLUMNS).expect("writer");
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
        assert_eq!(r.names(), names(COLUMNS));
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
    fn every_order_undoes_to_the_bits_and_smooth_columns_take_a_high_one() {
        let column: Vec<u64> = rows(300).iter().map(|r| r[6].to_bits()).collect();
        for order in 1..=MAX_ORDER {
            let mut forward = Differences::default();
            let mut back = Differences::default();
            for (r, &bits) in column.iter().enumerate() {
                let z = zigzag(forward.next(bits)[order.min(r)]);
                assert_eq!(
                    back.undo(unzigzag(z), order),
                    bits,
                    "order {order}, row {r}"
                );
            }
        }
        // The smooth sine is written with a predictor above order 1, and its block is far
        // smaller than its raw bits.
        let smooth: Vec<Vec<f64>> = rows(BLOCK_ROWS).iter().map(|r| vec![r[1]]).collect();
        let mut w = ZstTraceWriter::new(1).expect("writer");
        let mut file = Vec::new();
        for r in &smooth {
            w.push(r, &mut file).expect("push");
        }
        assert!(w.raw[4] > 1, "order {}", w.raw[4]);
        assert!(file.len() < BLOCK_ROWS * 8 / 4, "{} bytes", file.len());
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
        let mut forged = file_header(&names(COLUMNS));
        forged.extend_from_slice(&u32::MAX.to_le_bytes());
        let mut r = ZstTraceReader::open(&forged[..]).expect("open");
        assert!(matches!(
            r.next_row(&mut Vec::new()),
            Err(ZstTraceError::Corrupt { block: 0, .. })
        ));
    }
}
