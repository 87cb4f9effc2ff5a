//! PLY point clouds: reading, writing, and validation of untrusted PLY files.
//!
//! This module is responsible for turning a PLY file (ASCII, binary little endian or binary
//! big endian) into a [`PlyCloud`] — the `vertex` element's x/y/z widened to `f64`, every
//! other scalar vertex property kept unchanged as a typed [`Column`], and, on request, the
//! triangles of a `face` element — and for writing a [`PlyCloud`] back so that it reads back
//! bit for bit (in ASCII, but for the sign and payload of NaNs). Everything else (other
//! elements such as `range_grid`, vertex list properties, `comment` and `obj_info` lines)
//! is skipped and listed in [`PlyCloud::ignored`].
//!
//! Input is treated as untrusted: every failure is a [`PlyError`] naming the file and what
//! was expected; nothing here panics on bad input, and no buffer is sized from a count in
//! the file before that count has been checked against the bytes actually available.
//!
//! # Use of `ply-rs-bw`
//!
//! Binary payloads are decoded record by record with `ply_rs_bw::parser::Parser`
//! (`read_little_endian_element`, `read_big_endian_element`) into compact row types of
//! this module (`VertexRow`, `FaceRow`, `Discard`) that implement `PropertyAccess`; no
//! per-vertex map is built. `ply-rs-bw` caps its list pre-allocation at 65,536 entries, so
//! an absurd list length in a binary record only costs memory for entries that are
//! actually present. No panic in `ply-rs-bw` was found: its `unwrap`/`expect` calls on
//! these paths are guarded, and the property tests below feed it mutated, truncated and
//! randomly declared files through this module.
//!
//! The header and ASCII payloads are parsed here instead, because `ply-rs-bw` (checked in
//! version 4.0.1)
//! - reads each header line with an unbounded `read_line`, so a multi-gigabyte file without
//!   newlines would be loaded into one `String`;
//! - stores elements and properties in an `IndexMap` by name, so duplicate element or
//!   property names are silently merged (and the next `property` line may then be attached
//!   to the wrong element), which desynchronises the binary payload;
//! - reads ASCII values with a grammar of its own (`[+-]digits[.digits][e[+-]digits]`) that
//!   rejects values real scanners write and Rust parses fine (`nan` for a missing return,
//!   `inf`, `.5`, `5.`), and that costs about 440 ns per 5-value line.
//!
//! # ASCII records
//!
//! Each record is one line of at most 16 MiB, split on ASCII whitespace. Its tokens are
//! parsed in header order by the declared type of each property: `float` and `double` with
//! Rust's `str::parse` (signs, `.5`, `5.`, exponents, and `nan`, `inf` and `infinity` in
//! any case; NaN and infinite coordinates are read as such, for a later stage to count or
//! drop), integers as `i64` and then range checked for the declared width (a leading `+`
//! is accepted), and a list as its length, parsed by the list's count type, followed by
//! that many entries. Space for a list is reserved for no more entries than the line can
//! hold. A missing, extra or unparsable token is an error naming the line, the property
//! and what was expected. Lines of elements that are not kept (`range_grid`, or `face`
//! when no faces are wanted) are only counted, without looking at their values, but with
//! the same line-length limit and end-of-file check.
//!
//! The writer prints NaN as `nan` and the infinities as `inf` and `-inf`, so an ASCII file
//! written here reads back bit for bit except for the sign and payload of NaNs.
//!
//! # Measured speed
//!
//! `read_ply`, release build, warm page cache, best of 5 runs, on a shared 2-core
//! development machine, 2026-12-13 (runs there vary by up to about 30 %; the figures before
//! this module's ASCII tokenizer, measured on the same day, are in brackets):
//! - `data/bunny/bun000.ply` (ASCII, 40,256 vertices, 204,800 `range_grid` records,
//!   1.99 MB): 4.5-7 ms [24-42 ms]; the `range_grid` lines are now only counted.
//! - `data/bunny/bun_zipper.ply` (ASCII, 35,947 vertices with 5 floats, 69,451 faces,
//!   3.03 MB): 7-11 ms skipping the faces [25-37 ms], 12-20 ms reading them [27-40 ms].
//! - Synthetic 10,000,000 points (float x y z, float intensity, uchar red): binary little
//!   endian (170 MB) 0.6 s to read, 0.4-1.0 s to write; ASCII (461 MB) 2.2 s to read
//!   [5.1-5.5 s], 4.0-5.1 s to write. ASCII reading is now dominated by Rust's float
//!   parsing, about 220 ns per 5-value line [510-550 ns].

use std::collections::HashSet;
use std::fmt;
use std::fs::File;
use std::io::{self, BufRead, BufReader, ErrorKind, Read, Write};
use std::path::{Path, PathBuf};

use ply_rs_bw::parser::{ParseError, Parser};
use ply_rs_bw::ply::{
    Addable, ElementDef, Property, PropertyAccess, PropertyAccessResult, PropertyDef, PropertyType,
    ScalarType as PlyScalar,
};

use crate::io::atomic::write_atomically;

/// Longest accepted header line: 64 KiB, not counting its newline. A longer line is refused
/// once one byte more than this has been read, without reading the rest of it.
pub const MAX_HEADER_LINE: usize = 64 * 1024;
/// Largest accepted header: 16 MiB; reading stops at the first line that ends past this.
pub const MAX_HEADER_BYTES: u64 = 16 << 20;
/// Longest accepted ASCII payload line: 16 MiB, not counting its newline. A longer line is
/// refused once more than this has been read (at most one read buffer more), without
/// reading the rest of it; lines of skipped elements too.
pub const MAX_ASCII_LINE: usize = 16 << 20;
/// Upper bound on pre-allocated records when the input size is unknown (streams).
const STREAM_PREALLOC: usize = 1 << 16;
/// Buffer size used by [`read_ply`].
const READ_BUFFER: usize = 1 << 20;
/// Output is handed to the writer in chunks of about this many bytes.
const WRITE_CHUNK: usize = 1 << 16;
/// At most this much trailing data is scanned after the last element.
const TRAILING_SCAN: u64 = 1 << 20;
/// Non-position vertex properties stored inline in a [`VertexRow`] before spilling to a `Vec`.
const INLINE_EXTRAS: usize = 16;

// ---------------------------------------------------------------------------------------
// Public data types
// ---------------------------------------------------------------------------------------

/// Scalar type of a PLY property.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ScalarType {
    /// `char` / `int8`
    I8,
    /// `uchar` / `uint8`
    U8,
    /// `short` / `int16`
    I16,
    /// `ushort` / `uint16`
    U16,
    /// `int` / `int32`
    I32,
    /// `uint` / `uint32`
    U32,
    /// `float` / `float32`
    F32,
    /// `double` / `float64`
    F64,
}

impl ScalarType {
    /// All scalar types, smallest integer first.
    pub const ALL: [ScalarType; 8] = [
        ScalarType::I8,
        ScalarType::U8,
        ScalarType::I16,
        ScalarType::U16,
        ScalarType::I32,
        ScalarType::U32,
        ScalarType::F32,
        ScalarType::F64,
    ];

    /// Size of one value in a binary payload, in bytes.
    pub fn size(self) -> usize {
        match self {
            ScalarType::I8 | ScalarType::U8 => 1,
            ScalarType::I16 | ScalarType::U16 => 2,
            ScalarType::I32 | ScalarType::U32 | ScalarType::F32 => 4,
            ScalarType::F64 => 8,
        }
    }

    /// Canonical PLY name (`char`, `uchar`, `short`, `ushort`, `int`, `uint`, `float`, `double`).
    pub fn ply_name(self) -> &'static str {
        match self {
            ScalarType::I8 => "char",
            ScalarType::U8 => "uchar",
            ScalarType::I16 => "short",
            ScalarType::U16 => "ushort",
            ScalarType::I32 => "int",
            ScalarType::U32 => "uint",
            ScalarType::F32 => "float",
            ScalarType::F64 => "double",
        }
    }

    /// Parses a PLY type name, canonical or alias (`int8`, `uint8`, … `float32`, `float64`).
    pub fn from_ply_name(name: &str) -> Option<ScalarType> {
        Some(match name {
            "char" | "int8" => ScalarType::I8,
            "uchar" | "uint8" => ScalarType::U8,
            "short" | "int16" => ScalarType::I16,
            "ushort" | "uint16" => ScalarType::U16,
            "int" | "int32" => ScalarType::I32,
            "uint" | "uint32" => ScalarType::U32,
            "float" | "float32" => ScalarType::F32,
            "double" | "float64" => ScalarType::F64,
            _ => return None,
        })
    }

    /// `true` for `F32` and `F64`.
    pub fn is_float(self) -> bool {
        matches!(self, ScalarType::F32 | ScalarType::F64)
    }

    fn to_ply(self) -> PlyScalar {
        match self {
            ScalarType::I8 => PlyScalar::Char,
            ScalarType::U8 => PlyScalar::UChar,
            ScalarType::I16 => PlyScalar::Short,
            ScalarType::U16 => PlyScalar::UShort,
            ScalarType::I32 => PlyScalar::Int,
            ScalarType::U32 => PlyScalar::UInt,
            ScalarType::F32 => PlyScalar::Float,
            ScalarType::F64 => PlyScalar::Double,
        }
    }
}

impl fmt::Display for ScalarType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.ply_name())
    }
}

/// Values of one vertex property, one entry per point.
#[derive(Debug, Clone, PartialEq)]
pub enum ColumnData {
    /// `char` values.
    I8(Vec<i8>),
    /// `uchar` values.
    U8(Vec<u8>),
    /// `short` values.
    I16(Vec<i16>),
    /// `ushort` values.
    U16(Vec<u16>),
    /// `int` values.
    I32(Vec<i32>),
    /// `uint` values.
    U32(Vec<u32>),
    /// `float` values.
    F32(Vec<f32>),
    /// `double` values.
    F64(Vec<f64>),
}

impl ColumnData {
    /// An empty column of type `ty` with room for `capacity` values.
    pub fn with_capacity(ty: ScalarType, capacity: usize) -> ColumnData {
        match ty {
            ScalarType::I8 => ColumnData::I8(Vec::with_capacity(capacity)),
            ScalarType::U8 => ColumnData::U8(Vec::with_capacity(capacity)),
            ScalarType::I16 => ColumnData::I16(Vec::with_capacity(capacity)),
            ScalarType::U16 => ColumnData::U16(Vec::with_capacity(capacity)),
            ScalarType::I32 => ColumnData::I32(Vec::with_capacity(capacity)),
            ScalarType::U32 => ColumnData::U32(Vec::with_capacity(capacity)),
            ScalarType::F32 => ColumnData::F32(Vec::with_capacity(capacity)),
            ScalarType::F64 => ColumnData::F64(Vec::with_capacity(capacity)),
        }
    }

    /// Number of values.
    pub fn len(&self) -> usize {
        match self {
            ColumnData::I8(v) => v.len(),
            ColumnData::U8(v) => v.len(),
            ColumnData::I16(v) => v.len(),
            ColumnData::U16(v) => v.len(),
            ColumnData::I32(v) => v.len(),
            ColumnData::U32(v) => v.len(),
            ColumnData::F32(v) => v.len(),
            ColumnData::F64(v) => v.len(),
        }
    }

    /// `true` if the column holds no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// An empty column of the same type.
    pub fn empty_like(&self) -> ColumnData {
        ColumnData::with_capacity(self.scalar_type(), 0)
    }

    /// Appends `other`'s values when it has the same type; `false` (and no
    /// change) otherwise.
    pub fn extend_from(&mut self, other: &ColumnData) -> bool {
        macro_rules! same {
            ($($v:ident),*) => {
                match (self, other) {
                    $((ColumnData::$v(a), ColumnData::$v(b)) => { a.extend_from_slice(b); true })*
                    _ => false,
                }
            };
        }
        same!(I8, U8, I16, U16, I32, U32, F32, F64)
    }

    /// The values at the given rows, in that order.
    pub fn select(&self, rows: &[usize]) -> ColumnData {
        macro_rules! pick {
            ($($v:ident),*) => {
                match self {
                    $(ColumnData::$v(a) => ColumnData::$v(rows.iter().map(|&i| a[i]).collect()),)*
                }
            };
        }
        pick!(I8, U8, I16, U16, I32, U32, F32, F64)
    }

    /// The PLY type of the values.
    pub fn scalar_type(&self) -> ScalarType {
        match self {
            ColumnData::I8(_) => ScalarType::I8,
            ColumnData::U8(_) => ScalarType::U8,
            ColumnData::I16(_) => ScalarType::I16,
            ColumnData::U16(_) => ScalarType::U16,
            ColumnData::I32(_) => ScalarType::I32,
            ColumnData::U32(_) => ScalarType::U32,
            ColumnData::F32(_) => ScalarType::F32,
            ColumnData::F64(_) => ScalarType::F64,
        }
    }

    /// Appends a value stored by [`VertexRow`] as raw bits (see `VertexRow`'s setters).
    #[inline]
    fn push_bits(&mut self, bits: u64) {
        match self {
            ColumnData::I8(v) => v.push(bits as u8 as i8),
            ColumnData::U8(v) => v.push(bits as u8),
            ColumnData::I16(v) => v.push(bits as u16 as i16),
            ColumnData::U16(v) => v.push(bits as u16),
            ColumnData::I32(v) => v.push(bits as u32 as i32),
            ColumnData::U32(v) => v.push(bits as u32),
            ColumnData::F32(v) => v.push(f32::from_bits(bits as u32)),
            ColumnData::F64(v) => v.push(f64::from_bits(bits)),
        }
    }
}

/// One named scalar vertex property other than x, y, z.
#[derive(Debug, Clone, PartialEq)]
pub struct Column {
    /// Property name as in the header.
    pub name: String,
    /// The values, in point order.
    pub data: ColumnData,
}

/// Payload encoding of a PLY file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Encoding {
    /// `format ascii 1.0`
    Ascii,
    /// `format binary_little_endian 1.0`
    BinaryLittleEndian,
    /// `format binary_big_endian 1.0`
    BinaryBigEndian,
}

impl Encoding {
    /// The keyword used on the `format` line.
    pub fn ply_name(self) -> &'static str {
        match self {
            Encoding::Ascii => "ascii",
            Encoding::BinaryLittleEndian => "binary_little_endian",
            Encoding::BinaryBigEndian => "binary_big_endian",
        }
    }
}

impl fmt::Display for Encoding {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.ply_name())
    }
}

/// A point cloud as read from or written to a PLY file.
#[derive(Debug, Clone, PartialEq)]
pub struct PlyCloud {
    /// x, y, z of the vertex element, widened to f64.
    pub positions: Vec<[f64; 3]>,
    /// F32 or F64 as in the file (F64 if any of x, y, z is a double, so that writing the
    /// cloud back loses nothing); the type x, y, z are written with.
    pub position_type: ScalarType,
    /// Every other scalar vertex property, in file order, values unchanged.
    pub columns: Vec<Column>,
    /// Human-readable notes on what was read but not kept (other elements, vertex list
    /// properties, header comments and `obj_info` lines, trailing data).
    pub ignored: Vec<String>,
    /// Payload encoding as read (ignored by the writer, which takes an explicit encoding).
    pub encoding: Encoding,
    /// Triangles of the `face` element (indices into `positions`), only when requested
    /// with [`ReadOptions::want_faces`] and the file has a `face` element; polygons are
    /// fan-triangulated and faces with fewer than 3 vertices are dropped (and noted).
    pub faces: Option<Vec<[u32; 3]>>,
}

impl PlyCloud {
    /// A cloud with the given positions, no columns, no faces, binary little endian.
    pub fn new(positions: Vec<[f64; 3]>, position_type: ScalarType) -> PlyCloud {
        PlyCloud {
            positions,
            position_type,
            columns: Vec::new(),
            encoding: Encoding::BinaryLittleEndian,
            ignored: Vec::new(),
            faces: None,
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// `true` if the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// The column called `name`, if any.
    pub fn column(&self, name: &str) -> Option<&Column> {
        self.columns.iter().find(|c| c.name == name)
    }
}

/// What to read besides the vertices.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReadOptions {
    /// Read the triangles of a `face` element into [`PlyCloud::faces`].
    pub want_faces: bool,
}

/// Where in the payload an error occurred.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PayloadPos {
    /// 1-based line number in an ASCII file.
    Line(usize),
    /// 0-based record index within the element, for binary files.
    Record(u64),
}

impl fmt::Display for PayloadPos {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PayloadPos::Line(n) => write!(f, "line {n}"),
            PayloadPos::Record(i) => write!(f, "record index {i}"),
        }
    }
}

/// Errors of PLY reading and writing. Every variant names the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlyError {
    /// The file could not be opened, read or written.
    #[error("{}: I/O error: {source}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// The header is malformed or unsupported.
    #[error("{}: invalid PLY header at line {line}: {message}", .path.display())]
    Header {
        /// The file.
        path: PathBuf,
        /// 1-based header line number.
        line: usize,
        /// What was wrong and what was expected.
        message: String,
    },
    /// The header declares more records than the file can possibly hold.
    #[error(
        "{}: element '{element}' declares {count} records; the payload up to and including \
         this element needs at least {needed} bytes, but only {available} bytes follow the header",
        .path.display()
    )]
    CountExceedsFile {
        /// The file.
        path: PathBuf,
        /// The element whose count does not fit.
        element: String,
        /// Its declared record count.
        count: u64,
        /// Minimum payload size implied by the counts so far.
        needed: u128,
        /// Bytes after the header.
        available: u64,
    },
    /// A record of the payload is malformed or missing.
    #[error("{}: element '{element}', {at}{}: {message}", .path.display(), property_suffix(.property.as_deref()))]
    Payload {
        /// The file.
        path: PathBuf,
        /// The element being read.
        element: String,
        /// Line (ASCII) or record index (binary).
        at: PayloadPos,
        /// The property being read, when known.
        property: Option<String>,
        /// What was wrong and what was expected.
        message: String,
    },
    /// The header has no `vertex` element.
    #[error("{}: the header has no 'vertex' element", .path.display())]
    MissingVertex {
        /// The file.
        path: PathBuf,
    },
    /// The `vertex` element lacks x, y or z.
    #[error("{}: the 'vertex' element has no property {missing} (x, y and z are required)", .path.display())]
    MissingXyz {
        /// The file.
        path: PathBuf,
        /// The missing coordinate names, e.g. `"z"` or `"y, z"`.
        missing: String,
    },
    /// x, y or z is not `float`/`double`.
    #[error(
        "{}: vertex property '{property}' is declared as '{found}', but x, y and z must be float or double",
        .path.display()
    )]
    PositionType {
        /// The file.
        path: PathBuf,
        /// `x`, `y` or `z`.
        property: String,
        /// The declared type.
        found: String,
    },
    /// The cloud cannot be written (inconsistent lengths, bad column names, ...).
    #[error("{}: cannot write PLY: {message}", .path.display())]
    InvalidCloud {
        /// The destination file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
}

fn property_suffix(property: Option<&str>) -> String {
    match property {
        Some(p) => format!(", property '{p}'"),
        None => String::new(),
    }
}

fn io_error(path: &Path, source: io::Error) -> PlyError {
    PlyError::Io {
        path: path.to_path_buf(),
        source,
    }
}

// ---------------------------------------------------------------------------------------
// Reading: public entry points
// ---------------------------------------------------------------------------------------

/// Reads the PLY file at `path`.
///
/// Because the file size is known, record counts in the header are checked against it
/// before anything is allocated ([`PlyError::CountExceedsFile`]).
///
/// # Errors
///
/// Any I/O failure, malformed header or payload, missing or non-float x/y/z, or (with
/// `want_faces`) a malformed face element; see [`PlyError`].
pub fn read_ply(path: &Path, opts: &ReadOptions) -> Result<PlyCloud, PlyError> {
    let file = File::open(path).map_err(|e| io_error(path, e))?;
    let size = file
        .metadata()
        .ok()
        .filter(|m| m.is_file())
        .map(|m| m.len());
    read_impl(
        BufReader::with_capacity(READ_BUFFER, file),
        path,
        opts,
        size,
    )
}

/// Reads a PLY file from `reader`; `source` is used only in error messages.
///
/// The input size is unknown here, so record counts cannot be checked up front; instead
/// pre-allocation is capped and memory grows only with data actually read.
///
/// # Errors
///
/// As for [`read_ply`].
pub fn read_ply_from<R: std::io::BufRead>(
    reader: R,
    source: &Path,
    opts: &ReadOptions,
) -> Result<PlyCloud, PlyError> {
    read_impl(reader, source, opts, None)
}

/// Reads a PLY file held in memory; `source` is used only in error messages.
///
/// The input size is known, so this behaves exactly like [`read_ply`] on a file with these
/// bytes: record counts are checked against the size before anything is allocated.
///
/// # Errors
///
/// As for [`read_ply`].
pub fn read_ply_bytes(
    bytes: &[u8],
    source: &Path,
    opts: &ReadOptions,
) -> Result<PlyCloud, PlyError> {
    read_impl(bytes, source, opts, Some(bytes.len() as u64))
}

// ---------------------------------------------------------------------------------------
// Reading: input wrapper
// ---------------------------------------------------------------------------------------

/// A `BufRead` that counts consumed bytes (header size, position of a failure in a record).
///
/// It also keeps the first `keep` bytes handed out through `read_exact` since `kept` was
/// last cleared: the binary record reader clears it at the start of each record, so that
/// after a failure the record's leading values up to its first list length can be decoded
/// for the message (`ply-rs-bw` does not report them).
struct Src<R> {
    inner: R,
    pos: u64,
    kept: Vec<u8>,
    keep: usize,
}

impl<R> Src<R> {
    fn new(inner: R) -> Src<R> {
        Src {
            inner,
            pos: 0,
            kept: Vec::new(),
            keep: 0,
        }
    }

    #[inline]
    fn remember(&mut self, bytes: &[u8]) {
        let room = self.keep.saturating_sub(self.kept.len());
        if room > 0 {
            self.kept
                .extend_from_slice(bytes.get(..room.min(bytes.len())).unwrap_or_default());
        }
    }
}

impl<R: BufRead> Read for Src<R> {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(out)?;
        self.pos += n as u64;
        Ok(n)
    }

    // `ply-rs-bw` reads binary values one at a time through `read_exact`; serve them
    // straight from the buffer when possible.
    #[inline]
    fn read_exact(&mut self, out: &mut [u8]) -> io::Result<()> {
        let n = out.len();
        let served = match self.inner.fill_buf() {
            Ok(avail) if avail.len() >= n => {
                out.copy_from_slice(&avail[..n]);
                true
            }
            Ok(_) => false,
            Err(e) if e.kind() == ErrorKind::Interrupted => false,
            Err(e) => return Err(e),
        };
        if served {
            self.consume(n);
            self.remember(out);
            return Ok(());
        }
        let mut filled = 0;
        while filled < n {
            match self.read(&mut out[filled..]) {
                Ok(0) => {
                    return Err(io::Error::new(
                        ErrorKind::UnexpectedEof,
                        "unexpected end of file",
                    ))
                }
                Ok(k) => filled += k,
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
        self.remember(out);
        Ok(())
    }
}

impl<R: BufRead> BufRead for Src<R> {
    fn fill_buf(&mut self) -> io::Result<&[u8]> {
        self.inner.fill_buf()
    }

    fn consume(&mut self, amt: usize) {
        self.pos += amt as u64;
        self.inner.consume(amt);
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum LineStatus {
    Line,
    Eof,
    TooLong,
}

/// Reads one line (up to and including `\n`) into `buf`, reading at most `limit + 1` bytes.
fn read_bounded_line<R: BufRead>(
    src: &mut Src<R>,
    buf: &mut Vec<u8>,
    limit: usize,
) -> io::Result<LineStatus> {
    buf.clear();
    let n = (&mut *src).take(limit as u64 + 1).read_until(b'\n', buf)?;
    Ok(if n == 0 {
        LineStatus::Eof
    } else if buf.len() > limit && buf.last() != Some(&b'\n') {
        LineStatus::TooLong
    } else {
        LineStatus::Line
    })
}

// ---------------------------------------------------------------------------------------
// Reading: header
// ---------------------------------------------------------------------------------------

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PropKind {
    Scalar(ScalarType),
    /// (count type, item type)
    List(ScalarType, ScalarType),
}

impl fmt::Display for PropKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PropKind::Scalar(t) => write!(f, "{t}"),
            PropKind::List(c, t) => write!(f, "list {c} {t}"),
        }
    }
}

#[derive(Debug, Clone)]
struct PropInfo {
    name: String,
    kind: PropKind,
}

#[derive(Debug, Clone)]
struct ElemInfo {
    name: String,
    count: u64,
    props: Vec<PropInfo>,
    /// Header line of the `element` statement.
    line: usize,
}

impl ElemInfo {
    /// Byte offset (binary), count type and item type of the first list property, if any.
    fn first_list(&self) -> Option<(u64, ScalarType, ScalarType)> {
        let mut offset = 0u64;
        for p in &self.props {
            match p.kind {
                PropKind::Scalar(t) => offset += t.size() as u64,
                PropKind::List(c, t) => return Some((offset, c, t)),
            }
        }
        None
    }

    fn has_list(&self) -> bool {
        self.props
            .iter()
            .any(|p| matches!(p.kind, PropKind::List(..)))
    }

    /// Smallest possible size of one record.
    fn min_record_bytes(&self, encoding: Encoding) -> u64 {
        match encoding {
            // Every value is at least one character followed by a separator or newline; a
            // line with no properties is at least its newline.
            Encoding::Ascii => (2 * self.props.len() as u64).max(1),
            _ => self
                .props
                .iter()
                .map(|p| match p.kind {
                    PropKind::Scalar(t) | PropKind::List(t, _) => t.size() as u64,
                })
                .sum(),
        }
    }

    fn to_ply_def(&self) -> ElementDef {
        let mut def = ElementDef::new(self.name.clone());
        def.count = usize::try_from(self.count).unwrap_or(usize::MAX);
        for p in &self.props {
            let ty = match p.kind {
                PropKind::Scalar(t) => PropertyType::Scalar(t.to_ply()),
                PropKind::List(c, t) => PropertyType::List(c.to_ply(), t.to_ply()),
            };
            def.properties.add(PropertyDef::new(p.name.clone(), ty));
        }
        def
    }

    fn prop(&self, name: &str) -> Option<&PropInfo> {
        self.props.iter().find(|p| p.name == name)
    }
}

#[derive(Debug)]
struct HeaderInfo {
    encoding: Encoding,
    elements: Vec<ElemInfo>,
    comments: usize,
    obj_infos: usize,
    /// Number of header lines, `end_header` included.
    lines: usize,
}

fn is_version(s: &str) -> bool {
    match s.split_once('.') {
        Some((a, b)) => {
            !a.is_empty()
                && !b.is_empty()
                && a.bytes().all(|c| c.is_ascii_digit())
                && b.bytes().all(|c| c.is_ascii_digit())
        }
        None => false,
    }
}

fn parse_type(name: &str) -> Result<ScalarType, String> {
    ScalarType::from_ply_name(name).ok_or_else(|| {
        format!(
            "unknown property type '{}' (expected char, uchar, short, ushort, int, uint, float, \
             double or an int8/uint8/.../float32/float64 alias)",
            shorten(name)
        )
    })
}

/// Parses the header up to and including `end_header`.
fn parse_header<R: BufRead>(src: &mut Src<R>, path: &Path) -> Result<HeaderInfo, PlyError> {
    let err = |line: usize, message: String| PlyError::Header {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut buf = Vec::with_capacity(256);
    let mut line_no = 1usize;
    let first = read_bounded_line(src, &mut buf, MAX_HEADER_LINE).map_err(|e| io_error(path, e))?;
    if first != LineStatus::Line || buf.trim_ascii() != b"ply" {
        return Err(err(
            1,
            "not a PLY file: the first line must be 'ply'".to_string(),
        ));
    }

    let mut encoding: Option<Encoding> = None;
    let mut elements: Vec<ElemInfo> = Vec::new();
    let mut comments = 0usize;
    let mut obj_infos = 0usize;
    // Names seen so far (element names; property names of the current element), so that a
    // header of many elements or properties is checked for repeats in linear time.
    let mut element_names: HashSet<String> = HashSet::new();
    let mut property_names: HashSet<String> = HashSet::new();
    loop {
        line_no += 1;
        match read_bounded_line(src, &mut buf, MAX_HEADER_LINE).map_err(|e| io_error(path, e))? {
            LineStatus::Line => {}
            LineStatus::Eof => {
                return Err(err(
                    line_no,
                    "end of file before 'end_header' (header incomplete)".to_string(),
                ))
            }
            LineStatus::TooLong => {
                return Err(err(
                    line_no,
                    format!(
                        "header line longer than {MAX_HEADER_LINE} bytes (binary data before \
                         'end_header'?)"
                    ),
                ))
            }
        }
        if src.pos > MAX_HEADER_BYTES {
            return Err(err(
                line_no,
                format!("header larger than {MAX_HEADER_BYTES} bytes without 'end_header'"),
            ));
        }
        let text = std::str::from_utf8(&buf).map_err(|_| {
            err(
                line_no,
                "header line is not valid text (binary data before 'end_header'?)".to_string(),
            )
        })?;
        let toks: Vec<&str> = text.split_ascii_whitespace().collect();
        match toks.as_slice() {
            [] => {} // blank line: tolerated
            ["comment", ..] => comments += 1,
            ["obj_info", ..] => obj_infos += 1,
            ["end_header"] => break,
            ["format", enc, ver] => {
                if encoding.is_some() {
                    return Err(err(line_no, "second 'format' line".to_string()));
                }
                let e = match *enc {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::BinaryLittleEndian,
                    "binary_big_endian" => Encoding::BinaryBigEndian,
                    other => {
                        return Err(err(
                            line_no,
                            format!(
                                "unknown format '{}' (expected ascii, binary_little_endian or \
                                 binary_big_endian)",
                                shorten(other)
                            ),
                        ))
                    }
                };
                if !is_version(ver) {
                    return Err(err(
                        line_no,
                        format!("invalid format version '{}' (expected 1.0)", shorten(ver)),
                    ));
                }
                encoding = Some(e);
            }
            ["format", ..] => {
                return Err(err(
                    line_no,
                    "malformed format line (expected 'format <encoding> 1.0')".to_string(),
                ))
            }
            ["element", name, count] => {
                let count: u64 = count.parse().map_err(|_| {
                    err(
                        line_no,
                        format!(
                            "element '{}' has count '{}', expected a non-negative integer",
                            shorten(name),
                            shorten(count)
                        ),
                    )
                })?;
                if usize::try_from(count).is_err() {
                    return Err(err(
                        line_no,
                        format!("element '{}' count {count} is too large", shorten(name)),
                    ));
                }
                if !element_names.insert((*name).to_string()) {
                    return Err(err(
                        line_no,
                        format!("element '{}' declared twice", shorten(name)),
                    ));
                }
                property_names.clear();
                elements.push(ElemInfo {
                    name: (*name).to_string(),
                    count,
                    props: Vec::new(),
                    line: line_no,
                });
            }
            ["element", ..] => {
                return Err(err(
                    line_no,
                    "malformed element line (expected 'element <name> <count>')".to_string(),
                ))
            }
            ["property", rest @ ..] => {
                let (name, kind) = match rest {
                    ["list", count_ty, item_ty, name] => {
                        let c = parse_type(count_ty).map_err(|m| err(line_no, m))?;
                        let t = parse_type(item_ty).map_err(|m| err(line_no, m))?;
                        if c.is_float() {
                            return Err(err(
                                line_no,
                                format!(
                                    "list property '{}' has count type '{count_ty}', expected \
                                     an integer type",
                                    shorten(name)
                                ),
                            ));
                        }
                        (*name, PropKind::List(c, t))
                    }
                    [ty, name] if *ty != "list" => (
                        *name,
                        PropKind::Scalar(parse_type(ty).map_err(|m| err(line_no, m))?),
                    ),
                    _ => {
                        return Err(err(
                            line_no,
                            "malformed property line (expected 'property <type> <name>' or \
                             'property list <count type> <item type> <name>')"
                                .to_string(),
                        ))
                    }
                };
                let Some(elem) = elements.last_mut() else {
                    return Err(err(
                        line_no,
                        format!("property '{}' before any element", shorten(name)),
                    ));
                };
                if !property_names.insert(name.to_string()) {
                    return Err(err(
                        line_no,
                        format!(
                            "property '{}' declared twice in element '{}'",
                            shorten(name),
                            elem.name
                        ),
                    ));
                }
                elem.props.push(PropInfo {
                    name: name.to_string(),
                    kind,
                });
            }
            [other, ..] => {
                return Err(err(
                    line_no,
                    format!(
                        "unknown header keyword '{}' (expected format, comment, obj_info, \
                         element, property or end_header)",
                        shorten(other)
                    ),
                ))
            }
        }
    }
    let encoding =
        encoding.ok_or_else(|| err(line_no, "no 'format' line before 'end_header'".to_string()))?;
    Ok(HeaderInfo {
        encoding,
        elements,
        comments,
        obj_infos,
        lines: line_no,
    })
}

/// Rejects headers whose counts need more bytes than `available` (known file size only).
fn check_counts_fit(header: &HeaderInfo, path: &Path, available: u64) -> Result<(), PlyError> {
    // An ASCII file may lack the newline after its last value.
    let slack = u128::from(header.encoding == Encoding::Ascii);
    let mut needed: u128 = 0;
    for e in &header.elements {
        needed = needed.saturating_add(
            u128::from(e.count).saturating_mul(u128::from(e.min_record_bytes(header.encoding))),
        );
        if needed > u128::from(available) + slack {
            return Err(PlyError::CountExceedsFile {
                path: path.to_path_buf(),
                element: e.name.clone(),
                count: e.count,
                needed,
                available,
            });
        }
    }
    Ok(())
}

/// Truncates `s` for use in a message.
fn shorten(s: &str) -> String {
    const MAX: usize = 40;
    if s.len() <= MAX {
        return s.to_string();
    }
    let mut cut = MAX;
    while !s.is_char_boundary(cut) {
        cut -= 1;
    }
    format!("{}...", &s[..cut])
}

// ---------------------------------------------------------------------------------------
// Reading: row types
// ---------------------------------------------------------------------------------------

/// One vertex: x/y/z plus the other scalar properties as raw bits, in file order.
///
/// `ply-rs-bw` (binary) and [`parse_ascii_record`] (ASCII) call the setters in property
/// order, so the k-th non-position scalar set here belongs to the k-th column. Up to
/// [`INLINE_EXTRAS`] values live inline; only wider vertices allocate.
struct VertexRow {
    xyz: [f64; 3],
    len: usize,
    inline: [u64; INLINE_EXTRAS],
    spill: Vec<u64>,
}

impl VertexRow {
    #[inline]
    fn push(&mut self, bits: u64) -> PropertyAccessResult {
        match self.inline.get_mut(self.len) {
            Some(slot) => *slot = bits,
            None => self.spill.push(bits),
        }
        self.len += 1;
        PropertyAccessResult::Set
    }

    #[inline]
    fn get(&self, k: usize) -> Option<u64> {
        if k >= self.len {
            None
        } else if k < INLINE_EXTRAS {
            self.inline.get(k).copied()
        } else {
            self.spill.get(k - INLINE_EXTRAS).copied()
        }
    }

    /// Stores `v` if `name` is a coordinate; returns whether it was one.
    #[inline]
    fn set_coord(&mut self, name: &str, v: f64) -> bool {
        let k = match name {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => return false,
        };
        self.xyz[k] = v;
        true
    }
}

impl PropertyAccess for VertexRow {
    fn new() -> Self {
        VertexRow {
            xyz: [0.0; 3],
            len: 0,
            inline: [0; INLINE_EXTRAS],
            spill: Vec::new(),
        }
    }
    // x, y, z are validated to be float/double before reading, so integer setters only
    // ever see columns.
    fn set_char(&mut self, _: &str, v: i8) -> PropertyAccessResult {
        self.push(u64::from(v as u8))
    }
    fn set_uchar(&mut self, _: &str, v: u8) -> PropertyAccessResult {
        self.push(u64::from(v))
    }
    fn set_short(&mut self, _: &str, v: i16) -> PropertyAccessResult {
        self.push(u64::from(v as u16))
    }
    fn set_ushort(&mut self, _: &str, v: u16) -> PropertyAccessResult {
        self.push(u64::from(v))
    }
    fn set_int(&mut self, _: &str, v: i32) -> PropertyAccessResult {
        self.push(u64::from(v as u32))
    }
    fn set_uint(&mut self, _: &str, v: u32) -> PropertyAccessResult {
        self.push(u64::from(v))
    }
    fn set_float(&mut self, name: &str, v: f32) -> PropertyAccessResult {
        if self.set_coord(name, f64::from(v)) {
            PropertyAccessResult::Set
        } else {
            self.push(u64::from(v.to_bits()))
        }
    }
    fn set_double(&mut self, name: &str, v: f64) -> PropertyAccessResult {
        if self.set_coord(name, v) {
            PropertyAccessResult::Set
        } else {
            self.push(v.to_bits())
        }
    }
    // Vertex list properties reach the default `set_list_*` -> `set_property`, which
    // ignores them (they are dropped and noted).
}

/// One face: the vertex index list, if present.
struct FaceRow {
    vertex_indices: Option<Property>,
    vertex_index: Option<Property>,
}

impl PropertyAccess for FaceRow {
    fn new() -> Self {
        FaceRow {
            vertex_indices: None,
            vertex_index: None,
        }
    }
    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        match name {
            "vertex_indices" => self.vertex_indices = Some(property),
            "vertex_index" => self.vertex_index = Some(property),
            _ => return PropertyAccessResult::Ignored,
        }
        PropertyAccessResult::Set
    }
}

/// Row type for skipped binary elements: zero-sized, ignores every value.
struct Discard;

impl PropertyAccess for Discard {
    fn new() -> Self {
        Discard
    }
}

// ---------------------------------------------------------------------------------------
// Reading: payload
// ---------------------------------------------------------------------------------------

/// Error raised by a record consumer, completed with element and position by the caller.
struct SinkError {
    property: Option<String>,
    message: String,
}

/// A problem on an ASCII line: the property being read (when known) and the message.
type LineError = (Option<String>, String);

struct RecordReader<'p, R> {
    src: Src<R>,
    path: &'p Path,
    encoding: Encoding,
    /// Last line consumed (ASCII).
    line: usize,
    buf: Vec<u8>,
}

impl<R: BufRead> RecordReader<'_, R> {
    fn payload_error(
        &self,
        elem: &ElemInfo,
        at: PayloadPos,
        property: Option<String>,
        message: String,
    ) -> PlyError {
        PlyError::Payload {
            path: self.path.to_path_buf(),
            element: elem.name.clone(),
            at,
            property,
            message,
        }
    }

    /// The file ended at line `self.line` after `found` of `elem`'s records.
    fn truncated(&self, elem: &ElemInfo, found: u64) -> PlyError {
        self.payload_error(
            elem,
            PayloadPos::Line(self.line),
            None,
            format!(
                "unexpected end of file: the header declares {} '{}' records, but only {found} \
                 were found",
                elem.count, elem.name
            ),
        )
    }

    fn line_too_long(&self, elem: &ElemInfo) -> PlyError {
        self.payload_error(
            elem,
            PayloadPos::Line(self.line),
            None,
            format!("line longer than {MAX_ASCII_LINE} bytes"),
        )
    }

    /// Decodes every record of `elem` into `E` and hands it to `sink`: ASCII lines with
    /// [`parse_ascii_record`], binary records with `ply-rs-bw`.
    fn records<E: PropertyAccess>(
        &mut self,
        elem: &ElemInfo,
        mut sink: impl FnMut(E) -> Result<(), SinkError>,
    ) -> Result<(), PlyError> {
        match self.encoding {
            Encoding::Ascii => {
                for i in 0..elem.count {
                    self.line += 1;
                    let at = PayloadPos::Line(self.line);
                    match read_bounded_line(&mut self.src, &mut self.buf, MAX_ASCII_LINE)
                        .map_err(|e| io_error(self.path, e))?
                    {
                        LineStatus::Line => {}
                        LineStatus::Eof => return Err(self.truncated(elem, i)),
                        LineStatus::TooLong => return Err(self.line_too_long(elem)),
                    }
                    let Ok(line) = std::str::from_utf8(&self.buf) else {
                        return Err(self.payload_error(
                            elem,
                            at,
                            None,
                            "line is not valid text (binary data in an ASCII file?)".to_string(),
                        ));
                    };
                    let mut row = E::new();
                    if let Err((property, message)) = parse_ascii_record(line, elem, &mut row) {
                        return Err(self.payload_error(elem, at, property, message));
                    }
                    sink(row).map_err(|e| self.payload_error(elem, at, e.property, e.message))?;
                }
            }
            Encoding::BinaryLittleEndian | Encoding::BinaryBigEndian => {
                if elem.props.is_empty() {
                    // Records without properties occupy no bytes; do not loop over a count
                    // that may be huge.
                    return Ok(());
                }
                let def = elem.to_ply_def();
                let parser = Parser::<E>::new();
                let big = self.encoding == Encoding::BinaryBigEndian;
                // Keep each record's bytes up to its first list length, for messages.
                self.src.keep = elem.first_list().map_or(0, |(offset, count_type, _)| {
                    usize::try_from(offset).unwrap_or(0) + count_type.size()
                });
                for i in 0..elem.count {
                    let at = PayloadPos::Record(i);
                    let start = self.src.pos;
                    self.src.kept.clear();
                    let parsed = if big {
                        parser.read_big_endian_element(&mut self.src, &def)
                    } else {
                        parser.read_little_endian_element(&mut self.src, &def)
                    };
                    let row = match parsed {
                        Ok(row) => row,
                        Err(e) => {
                            let consumed = self.src.pos - start;
                            let (property, message) =
                                diagnose_binary(elem, consumed, &self.src.kept, big, &e);
                            return Err(self.payload_error(elem, at, property, message));
                        }
                    };
                    sink(row).map_err(|e| self.payload_error(elem, at, e.property, e.message))?;
                }
            }
        }
        Ok(())
    }

    /// Skips every record of an element the caller does not keep.
    ///
    /// Binary records are decoded and discarded. ASCII records are only counted as lines,
    /// without looking at their values, but with the same line-length limit and the same
    /// end-of-file check as records that are read.
    fn skip_records(&mut self, elem: &ElemInfo) -> Result<(), PlyError> {
        if self.encoding != Encoding::Ascii {
            return self.records::<Discard>(elem, |_| Ok(()));
        }
        let mut found = 0u64;
        // Bytes of the current line seen so far, newline excluded.
        let mut partial = 0usize;
        while found < elem.count {
            let chunk = match self.src.fill_buf() {
                Ok(chunk) => chunk,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(io_error(self.path, e)),
            };
            if chunk.is_empty() {
                // A last line without a newline is still a record.
                if partial > 0 {
                    found += 1;
                    self.line += 1;
                }
                if found < elem.count {
                    self.line += 1;
                    return Err(self.truncated(elem, found));
                }
                break;
            }
            let mut used = 0usize;
            let mut too_long = false;
            while found < elem.count {
                let rest = chunk.get(used..).unwrap_or_default();
                match rest.iter().position(|&b| b == b'\n') {
                    Some(k) => {
                        if partial + k > MAX_ASCII_LINE {
                            too_long = true;
                            break;
                        }
                        partial = 0;
                        used += k + 1;
                        found += 1;
                        self.line += 1;
                    }
                    None => {
                        partial += rest.len();
                        used = chunk.len();
                        too_long = partial > MAX_ASCII_LINE;
                        break;
                    }
                }
            }
            self.src.consume(used);
            if too_long {
                self.line += 1;
                return Err(self.line_too_long(elem));
            }
        }
        Ok(())
    }
}

/// A scalar type as read from one ASCII token.
trait AsciiValue: Sized {
    const TYPE: ScalarType;
    /// Parses `tok`; the error says what was wrong.
    fn parse_token(tok: &str) -> Result<Self, String>;
}

fn invalid_token(tok: &str, ty: ScalarType) -> String {
    format!("'{}' is not a valid {ty} value", shorten(tok))
}

// Integers of every declared width (at most 32 bits) are parsed as i64 and then range
// checked, so that an out-of-range value is reported as such, a leading '+' is accepted
// and `-0` reads as 0 for unsigned types too.
macro_rules! ascii_integer {
    ($($t:ty => $ty:ident),*) => {$(
        impl AsciiValue for $t {
            const TYPE: ScalarType = ScalarType::$ty;
            #[inline]
            fn parse_token(tok: &str) -> Result<Self, String> {
                let out_of_range = || {
                    format!(
                        "{} (out of range {} to {})",
                        invalid_token(tok, Self::TYPE),
                        <$t>::MIN,
                        <$t>::MAX
                    )
                };
                match tok.parse::<i64>() {
                    Ok(v) => <$t>::try_from(v).map_err(|_| out_of_range()),
                    Err(e) => Err(match e.kind() {
                        std::num::IntErrorKind::PosOverflow
                        | std::num::IntErrorKind::NegOverflow => out_of_range(),
                        _ => invalid_token(tok, Self::TYPE),
                    }),
                }
            }
        }
    )*};
}
ascii_integer!(i8 => I8, u8 => U8, i16 => I16, u16 => U16, i32 => I32, u32 => U32);

// Floats use Rust's own syntax: signs, `.5`, `5.`, exponents, and `nan`, `inf` and
// `infinity` in any case.
macro_rules! ascii_float {
    ($($t:ty => $ty:ident),*) => {$(
        impl AsciiValue for $t {
            const TYPE: ScalarType = ScalarType::$ty;
            #[inline]
            fn parse_token(tok: &str) -> Result<Self, String> {
                tok.parse::<$t>().map_err(|_| invalid_token(tok, Self::TYPE))
            }
        }
    )*};
}
ascii_float!(f32 => F32, f64 => F64);

/// Parses one ASCII record line into `row`, property by property in header order.
///
/// Tokens are separated by ASCII whitespace; each is parsed by its property's declared
/// type. A list is its length (parsed by the list's count type) followed by that many
/// entries. Missing and extra tokens are errors.
fn parse_ascii_record<E: PropertyAccess>(
    line: &str,
    elem: &ElemInfo,
    row: &mut E,
) -> Result<(), LineError> {
    let expected = || {
        if elem.has_list() {
            String::new()
        } else {
            format!(" (expected {} values per line)", elem.props.len())
        }
    };
    let mut toks = line.split_ascii_whitespace();
    for p in &elem.props {
        let name = p.name.as_str();
        let Some(tok) = toks.next() else {
            return Err((
                Some(p.name.clone()),
                format!(
                    "line ends before property '{name}' ({}){}",
                    p.kind,
                    expected()
                ),
            ));
        };
        let done = match p.kind {
            PropKind::Scalar(t) => set_scalar(row, name, t, tok),
            PropKind::List(c, t) => {
                list_len(tok, c).and_then(|n| set_list(row, name, t, n, &mut toks, line.len()))
            }
        };
        done.map_err(|m| (Some(p.name.clone()), m))?;
    }
    match toks.next() {
        Some(tok) => Err((
            None,
            format!(
                "unexpected extra value '{}' after the last property{}",
                shorten(tok),
                expected()
            ),
        )),
        None => Ok(()),
    }
}

#[inline]
fn set_scalar<E: PropertyAccess>(
    row: &mut E,
    name: &str,
    ty: ScalarType,
    tok: &str,
) -> Result<(), String> {
    // The setters' `PropertyAccessResult` only says whether the row kept the value.
    match ty {
        ScalarType::I8 => row.set_char(name, i8::parse_token(tok)?),
        ScalarType::U8 => row.set_uchar(name, u8::parse_token(tok)?),
        ScalarType::I16 => row.set_short(name, i16::parse_token(tok)?),
        ScalarType::U16 => row.set_ushort(name, u16::parse_token(tok)?),
        ScalarType::I32 => row.set_int(name, i32::parse_token(tok)?),
        ScalarType::U32 => row.set_uint(name, u32::parse_token(tok)?),
        ScalarType::F32 => row.set_float(name, f32::parse_token(tok)?),
        ScalarType::F64 => row.set_double(name, f64::parse_token(tok)?),
    };
    Ok(())
}

/// Parses a list length token by the list's count type.
fn list_len(tok: &str, count_type: ScalarType) -> Result<usize, String> {
    let n = match count_type {
        ScalarType::I8 => i8::parse_token(tok).map(i64::from),
        ScalarType::U8 => u8::parse_token(tok).map(i64::from),
        ScalarType::I16 => i16::parse_token(tok).map(i64::from),
        ScalarType::U16 => u16::parse_token(tok).map(i64::from),
        ScalarType::I32 => i32::parse_token(tok).map(i64::from),
        ScalarType::U32 => u32::parse_token(tok).map(i64::from),
        // Rejected by the header parser.
        ScalarType::F32 | ScalarType::F64 => Err(format!(
            "list count type {count_type} is not an integer type"
        )),
    }
    .map_err(|m| format!("list length: {m}"))?;
    usize::try_from(n).map_err(|_| {
        format!(
            "list length '{}' is not a non-negative integer",
            shorten(tok)
        )
    })
}

/// Reads `n` list entries from `toks`. Space is reserved for no more entries than a line
/// of `line_len` bytes can hold, whatever `n` says.
fn list_values<'a, T: AsciiValue>(
    toks: &mut impl Iterator<Item = &'a str>,
    n: usize,
    line_len: usize,
) -> Result<Vec<T>, String> {
    let mut values = Vec::with_capacity(n.min(line_len / 2 + 1));
    for j in 0..n {
        let Some(tok) = toks.next() else {
            return Err(format!(
                "list declares {n} entries, but the line has only {j}"
            ));
        };
        values.push(T::parse_token(tok).map_err(|m| format!("list entry {j}: {m}"))?);
    }
    Ok(values)
}

fn set_list<'a, E: PropertyAccess>(
    row: &mut E,
    name: &str,
    item: ScalarType,
    n: usize,
    toks: &mut impl Iterator<Item = &'a str>,
    line_len: usize,
) -> Result<(), String> {
    match item {
        ScalarType::I8 => row.set_list_char(name, list_values(toks, n, line_len)?),
        ScalarType::U8 => row.set_list_uchar(name, list_values(toks, n, line_len)?),
        ScalarType::I16 => row.set_list_short(name, list_values(toks, n, line_len)?),
        ScalarType::U16 => row.set_list_ushort(name, list_values(toks, n, line_len)?),
        ScalarType::I32 => row.set_list_int(name, list_values(toks, n, line_len)?),
        ScalarType::U32 => row.set_list_uint(name, list_values(toks, n, line_len)?),
        ScalarType::F32 => row.set_list_float(name, list_values(toks, n, line_len)?),
        ScalarType::F64 => row.set_list_double(name, list_values(toks, n, line_len)?),
    };
    Ok(())
}

/// Explains a binary decoding failure after `consumed` bytes of the record; `kept` holds the
/// record's leading bytes up to and including its first list length (see [`Src`]).
fn diagnose_binary(
    elem: &ElemInfo,
    consumed: u64,
    kept: &[u8],
    big_endian: bool,
    e: &ParseError,
) -> (Option<String>, String) {
    // Locate the property by byte offset. The first list's extent is known from its length
    // (kept); past it, offsets are unknown, unless the list is the record's last property.
    let mut offset = 0u64;
    let mut property = None;
    let mut ty = String::new();
    let mut list_detail = None;
    for (k, p) in elem.props.iter().enumerate() {
        let last = k + 1 == elem.props.len();
        let (found, next) = match p.kind {
            PropKind::Scalar(t) => (consumed < offset + t.size() as u64, None),
            PropKind::List(count_type, item) => {
                let items_start = offset + count_type.size() as u64;
                match list_length(kept, offset, count_type, big_endian) {
                    _ if consumed < items_start => (true, None),
                    // Refused by `ply-rs-bw` right after the length.
                    Some(n) if n < 0 => (true, None),
                    Some(n) => {
                        let n = n.unsigned_abs();
                        let end = u128::from(items_start)
                            + u128::from(n) * u128::from(item.size() as u64);
                        let found = u128::from(consumed) < end || last;
                        if found {
                            let present = (consumed - items_start) / item.size() as u64;
                            list_detail = Some(format!(
                                "the list declares {n} entries, but the file ends after {present}"
                            ));
                        }
                        (found, u64::try_from(end).ok())
                    }
                    None if consumed == items_start || last => (true, None),
                    None => break,
                }
            }
        };
        if found {
            property = Some(p.name.clone());
            ty = p.kind.to_string();
            break;
        }
        offset = match (p.kind, next) {
            (PropKind::Scalar(t), _) => offset + t.size() as u64,
            (PropKind::List(..), Some(end)) => end,
            (PropKind::List(..), None) => break,
        };
    }
    let message = if e.kind() == ErrorKind::UnexpectedEof {
        let what = match (&property, &list_detail) {
            (Some(_), Some(detail)) => format!("in its '{ty}' value: {detail}"),
            (Some(_), None) => format!("while reading its '{ty}' value"),
            (None, _) => format!("after {consumed} bytes of the record"),
        };
        format!(
            "unexpected end of file {what}; the header declares {} '{}' records",
            elem.count, elem.name
        )
    } else {
        e.to_string().replace(['\n', '\t'], " ")
    };
    (property, message)
}

/// Decodes a binary list length of type `count_type` at `offset` in `kept`.
fn list_length(kept: &[u8], offset: u64, count_type: ScalarType, big_endian: bool) -> Option<i64> {
    let start = usize::try_from(offset).ok()?;
    let bytes = kept.get(start..start.checked_add(count_type.size())?)?;
    let mut b = [0u8; 4];
    if big_endian {
        b.get_mut(4 - bytes.len()..)?.copy_from_slice(bytes);
    } else {
        b.get_mut(..bytes.len())?.copy_from_slice(bytes);
    }
    let raw = if big_endian {
        u32::from_be_bytes(b)
    } else {
        u32::from_le_bytes(b)
    };
    Some(match count_type {
        ScalarType::I8 => i64::from(raw as u8 as i8),
        ScalarType::U8 => i64::from(raw as u8),
        ScalarType::I16 => i64::from(raw as u16 as i16),
        ScalarType::U16 => i64::from(raw as u16),
        ScalarType::I32 => i64::from(raw as i32),
        ScalarType::U32 => i64::from(raw),
        ScalarType::F32 | ScalarType::F64 => return None,
    })
}

/// Positions in the vertex element and the columns kept.
struct VertexLayout {
    position_type: ScalarType,
    columns: Vec<(String, ScalarType)>,
    dropped_lists: Vec<String>,
}

fn vertex_layout(elem: &ElemInfo, path: &Path) -> Result<VertexLayout, PlyError> {
    let mut missing = Vec::new();
    let mut position_type = None;
    for axis in ["x", "y", "z"] {
        match elem.prop(axis) {
            None => missing.push(axis),
            Some(p) => match p.kind {
                // The widest of the three, so that writing the cloud back keeps every
                // coordinate exactly (a float widened to double is exact).
                PropKind::Scalar(t) if t.is_float() => {
                    if position_type != Some(ScalarType::F64) {
                        position_type = Some(t);
                    }
                }
                kind => {
                    return Err(PlyError::PositionType {
                        path: path.to_path_buf(),
                        property: axis.to_string(),
                        found: kind.to_string(),
                    })
                }
            },
        }
    }
    let position_type = match position_type {
        Some(t) if missing.is_empty() => t,
        _ => {
            return Err(PlyError::MissingXyz {
                path: path.to_path_buf(),
                missing: missing.join(", "),
            })
        }
    };
    let mut columns = Vec::new();
    let mut dropped_lists = Vec::new();
    for p in &elem.props {
        match p.kind {
            PropKind::Scalar(_) if matches!(p.name.as_str(), "x" | "y" | "z") => {}
            PropKind::Scalar(t) => columns.push((p.name.clone(), t)),
            PropKind::List(..) => dropped_lists.push(p.name.clone()),
        }
    }
    Ok(VertexLayout {
        position_type,
        columns,
        dropped_lists,
    })
}

/// Which element and property the faces come from.
struct FacePlan {
    element: usize,
    property: &'static str,
    /// Type of the list entries.
    item: ScalarType,
}

fn face_plan(header: &HeaderInfo, path: &Path) -> Result<Option<FacePlan>, PlyError> {
    let Some(element) = header.elements.iter().position(|e| e.name == "face") else {
        return Ok(None);
    };
    let Some(elem) = header.elements.get(element) else {
        return Ok(None);
    };
    let err = |message: String| PlyError::Header {
        path: path.to_path_buf(),
        line: elem.line,
        message,
    };
    let Some(property) = ["vertex_indices", "vertex_index"]
        .into_iter()
        .find(|n| elem.prop(n).is_some())
    else {
        return Err(err(
            "element 'face' has no 'vertex_indices' or 'vertex_index' list property".to_string(),
        ));
    };
    match elem.prop(property).map(|p| p.kind) {
        Some(PropKind::List(_, item)) if !item.is_float() => Ok(Some(FacePlan {
            element,
            property,
            item,
        })),
        other => Err(err(format!(
            "face property '{property}' is declared as '{}', expected a list of integers",
            other.map(|k| k.to_string()).unwrap_or_default()
        ))),
    }
}

/// Fan-triangulates one polygon into `out`; returns its vertex count.
fn fan_triangulate<T: Copy + Into<i64>>(
    list: &[T],
    vertex_count: u64,
    out: &mut Vec<[u32; 3]>,
) -> Result<usize, String> {
    let conv = |x: T| -> Result<u32, String> {
        let i: i64 = x.into();
        if i < 0 {
            return Err(format!("negative vertex index {i}"));
        }
        if i as u64 >= vertex_count {
            return Err(format!(
                "vertex index {i} out of range (the file has {vertex_count} vertices)"
            ));
        }
        u32::try_from(i).map_err(|_| format!("vertex index {i} does not fit in 32 bits"))
    };
    match list {
        [a, b, rest @ ..] if !rest.is_empty() => {
            let first = conv(*a)?;
            let mut prev = conv(*b)?;
            for &c in rest {
                let cur = conv(c)?;
                out.push([first, prev, cur]);
                prev = cur;
            }
        }
        _ => {
            for &x in list {
                conv(x)?;
            }
        }
    }
    Ok(list.len())
}

fn face_list(list: &Property, vertex_count: u64, out: &mut Vec<[u32; 3]>) -> Result<usize, String> {
    match list {
        Property::ListChar(v) => fan_triangulate(v, vertex_count, out),
        Property::ListUChar(v) => fan_triangulate(v, vertex_count, out),
        Property::ListShort(v) => fan_triangulate(v, vertex_count, out),
        Property::ListUShort(v) => fan_triangulate(v, vertex_count, out),
        Property::ListInt(v) => fan_triangulate(v, vertex_count, out),
        Property::ListUInt(v) => fan_triangulate(v, vertex_count, out),
        _ => Err("vertex index list is not a list of integers".to_string()),
    }
}

/// Entries to pre-allocate for `count` items: at most `fits` (the most the file's size
/// allows, when known), and at most [`STREAM_PREALLOC`] when the size is unknown.
fn prealloc(count: u64, fits: Option<u64>) -> usize {
    let n = match fits {
        Some(fits) => count.min(fits),
        None => count.min(STREAM_PREALLOC as u64),
    };
    usize::try_from(n).unwrap_or(usize::MAX)
}

/// Consumes up to [`TRAILING_SCAN`] bytes after the last element; describes them if they
/// are more than whitespace (ASCII) or present at all (binary).
fn trailing_note<R: BufRead>(src: &mut Src<R>, encoding: Encoding) -> io::Result<Option<String>> {
    let mut seen = 0u64;
    let mut significant = false;
    while seen < TRAILING_SCAN {
        let chunk = src.fill_buf()?;
        if chunk.is_empty() {
            break;
        }
        let n = chunk.len();
        significant |=
            encoding != Encoding::Ascii || chunk.iter().any(|b| !b.is_ascii_whitespace());
        seen += n as u64;
        src.consume(n);
    }
    if !significant {
        return Ok(None);
    }
    let more = seen >= TRAILING_SCAN && !src.fill_buf()?.is_empty();
    Ok(Some(if more {
        format!("trailing data after the last element: more than {seen} bytes ignored")
    } else {
        format!("trailing data after the last element: {seen} bytes ignored")
    }))
}

fn read_impl<R: BufRead>(
    reader: R,
    path: &Path,
    opts: &ReadOptions,
    total_len: Option<u64>,
) -> Result<PlyCloud, PlyError> {
    let mut src = Src::new(reader);
    let header = parse_header(&mut src, path)?;
    let encoding = header.encoding;

    let vertex_at = header
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| PlyError::MissingVertex {
            path: path.to_path_buf(),
        })?;
    let vertex_count = header.elements.get(vertex_at).map_or(0, |e| e.count);
    let layout = match header.elements.get(vertex_at) {
        Some(v) => vertex_layout(v, path)?,
        None => {
            return Err(PlyError::MissingVertex {
                path: path.to_path_buf(),
            })
        }
    };
    let faces_from = if opts.want_faces {
        face_plan(&header, path)?
    } else {
        None
    };
    // Bytes after the header, when the input size is known.
    let available = total_len.map(|total| total.saturating_sub(src.pos));
    if let Some(available) = available {
        check_counts_fit(&header, path, available)?;
    }

    let mut ignored = Vec::new();
    if header.obj_infos > 0 {
        ignored.push(format!(
            "obj_info: {} header lines not kept",
            header.obj_infos
        ));
    }
    if header.comments > 0 {
        ignored.push(format!(
            "comment: {} header lines not kept",
            header.comments
        ));
    }

    let mut rr = RecordReader {
        src,
        path,
        encoding,
        line: header.lines,
        buf: Vec::with_capacity(256),
    };
    let mut positions: Vec<[f64; 3]> = Vec::new();
    let mut columns: Vec<ColumnData> = Vec::new();
    let mut faces: Option<Vec<[u32; 3]>> = None;

    for (index, elem) in header.elements.iter().enumerate() {
        if index == vertex_at {
            for name in &layout.dropped_lists {
                ignored.push(format!("vertex: list property '{name}' dropped"));
            }
            // The count has been checked against the file size (when known).
            let cap = prealloc(elem.count, available.map(|_| elem.count));
            positions = Vec::with_capacity(cap);
            columns = layout
                .columns
                .iter()
                .map(|(_, t)| ColumnData::with_capacity(*t, cap))
                .collect();
            rr.records::<VertexRow>(elem, |row| {
                positions.push(row.xyz);
                for (k, col) in columns.iter_mut().enumerate() {
                    match row.get(k) {
                        Some(bits) => col.push_bits(bits),
                        None => {
                            return Err(SinkError {
                                property: None,
                                message: format!(
                                    "internal error: record delivered {} values for {} columns",
                                    row.len,
                                    layout.columns.len()
                                ),
                            })
                        }
                    }
                }
                Ok(())
            })?;
        } else if let Some(plan) = faces_from.as_ref().filter(|p| p.element == index) {
            for p in elem.props.iter().filter(|p| p.name != plan.property) {
                ignored.push(format!("face: property '{}' dropped", p.name));
            }
            // One triangle takes at least three index values of the payload.
            let tri_bytes = match encoding {
                Encoding::Ascii => 6,
                _ => 3 * plan.item.size() as u64,
            };
            let mut tris =
                Vec::with_capacity(prealloc(elem.count, available.map(|a| a / tri_bytes)));
            let mut degenerate = 0u64;
            let property = plan.property;
            rr.records::<FaceRow>(elem, |row| {
                let list = if property == "vertex_indices" {
                    row.vertex_indices
                } else {
                    row.vertex_index
                };
                let sink_err = |message: String| SinkError {
                    property: Some(property.to_string()),
                    message,
                };
                let Some(list) = list else {
                    return Err(sink_err("no vertex index list in this record".to_string()));
                };
                if face_list(&list, vertex_count, &mut tris).map_err(sink_err)? < 3 {
                    degenerate += 1;
                }
                Ok(())
            })?;
            if degenerate > 0 {
                ignored.push(format!(
                    "face: {degenerate} faces with fewer than 3 vertices dropped"
                ));
            }
            faces = Some(tris);
        } else {
            rr.skip_records(elem)?;
            ignored.push(format!("{}: {} elements", elem.name, elem.count));
        }
    }
    if let Some(note) = trailing_note(&mut rr.src, encoding).map_err(|e| io_error(path, e))? {
        ignored.push(note);
    }

    Ok(PlyCloud {
        positions,
        position_type: layout.position_type,
        columns: layout
            .columns
            .into_iter()
            .zip(columns)
            .map(|((name, _), data)| Column { name, data })
            .collect(),
        encoding,
        ignored,
        faces,
    })
}

// ---------------------------------------------------------------------------------------
// Writing
// ---------------------------------------------------------------------------------------

/// Writes `cloud` to `path` atomically (see [`write_atomically`]) with the given encoding.
///
/// # Errors
///
/// [`PlyError::InvalidCloud`] if the cloud cannot be written (see [`write_ply_to`]), and
/// [`PlyError::Io`] for I/O failures, including a missing destination folder.
pub fn write_ply(path: &Path, cloud: &PlyCloud, encoding: Encoding) -> Result<(), PlyError> {
    validate_cloud(cloud).map_err(|message| PlyError::InvalidCloud {
        path: path.to_path_buf(),
        message,
    })?;
    write_atomically(path, |w| write_unchecked(w, cloud, encoding)).map_err(|e| io_error(path, e))
}

/// Writes `cloud` as PLY to `w`.
///
/// The vertex element holds x, y, z as `float` or `double` (per `position_type`; for F32
/// each coordinate is cast to f32) followed by every column with its own type; faces, if
/// any, are written as `element face` with `property list uchar int vertex_indices`. ASCII
/// numbers are printed in Rust's shortest round-trip form, so they read back bit for bit;
/// NaN is written as `nan` and the infinities as `inf` and `-inf`, which read back as NaN
/// (sign and payload not kept) and as the same infinities. Binary output keeps every bit.
///
/// # Errors
///
/// An `InvalidInput` error, before anything is written, if: `position_type` is not F32/F64,
/// a column's length differs from the number of positions, a column name is empty,
/// contains whitespace or non-printable/non-ASCII characters, is x/y/z or repeats another,
/// a face index is out of range or above `i32::MAX`, or a finite coordinate does not fit
/// in f32 when writing F32. Otherwise any error of `w`.
pub fn write_ply_to<W: std::io::Write>(
    mut w: W,
    cloud: &PlyCloud,
    encoding: Encoding,
) -> Result<(), std::io::Error> {
    validate_cloud(cloud).map_err(|m| io::Error::new(ErrorKind::InvalidInput, m))?;
    write_unchecked(&mut w, cloud, encoding)
}

fn valid_identifier(name: &str) -> bool {
    !name.is_empty() && name.bytes().all(|b| b.is_ascii_graphic())
}

fn validate_cloud(cloud: &PlyCloud) -> Result<(), String> {
    let n = cloud.positions.len();
    let f32_positions = match cloud.position_type {
        ScalarType::F32 => true,
        ScalarType::F64 => false,
        other => return Err(format!("position_type must be F32 or F64, not {other}")),
    };
    let mut names: Vec<&str> = Vec::with_capacity(cloud.columns.len());
    for col in &cloud.columns {
        if !valid_identifier(&col.name) {
            return Err(format!(
                "column name {:?} is not a valid PLY identifier (non-empty printable ASCII \
                 without whitespace)",
                col.name
            ));
        }
        if matches!(col.name.as_str(), "x" | "y" | "z") {
            return Err(format!(
                "column name '{}' clashes with the positions",
                col.name
            ));
        }
        if names.contains(&col.name.as_str()) {
            return Err(format!("column name '{}' appears twice", col.name));
        }
        names.push(&col.name);
        if col.data.len() != n {
            return Err(format!(
                "column '{}' has {} values but the cloud has {n} positions",
                col.name,
                col.data.len()
            ));
        }
    }
    if f32_positions {
        for (i, p) in cloud.positions.iter().enumerate() {
            for (axis, &v) in ["x", "y", "z"].iter().zip(p) {
                if v.is_finite() && !(v as f32).is_finite() {
                    return Err(format!(
                        "point {i}: {axis} = {v} does not fit in a float (position_type F32)"
                    ));
                }
            }
        }
    }
    if let Some(faces) = &cloud.faces {
        for (f, tri) in faces.iter().enumerate() {
            for &v in tri {
                if v as usize >= n || v > i32::MAX as u32 {
                    return Err(format!(
                        "face {f}: vertex index {v} out of range ({n} positions)"
                    ));
                }
            }
        }
    }
    Ok(())
}

/// A value that can be written in binary PLY.
trait Wire: Copy {
    fn put(self, out: &mut Vec<u8>, big_endian: bool);
}

macro_rules! impl_wire {
    ($($t:ty),*) => {$(
        impl Wire for $t {
            #[inline]
            fn put(self, out: &mut Vec<u8>, big_endian: bool) {
                if big_endian {
                    out.extend_from_slice(&self.to_be_bytes());
                } else {
                    out.extend_from_slice(&self.to_le_bytes());
                }
            }
        }
    )*};
}
impl_wire!(i8, u8, i16, u16, i32, u32, f32, f64);

/// `nan`, `inf` or `-inf` for a value that is not finite (the reader parses these back;
/// the sign and payload of a NaN are not kept).
fn non_finite_text(v: f64) -> Option<&'static [u8]> {
    if v.is_nan() {
        Some(b"nan")
    } else if v == f64::INFINITY {
        Some(b"inf")
    } else if v == f64::NEG_INFINITY {
        Some(b"-inf")
    } else {
        None
    }
}

/// Shortest round-trip decimal; exponent form for very large or small magnitudes;
/// `nan`, `inf`, `-inf` for the non-finite values.
fn put_f64(out: &mut Vec<u8>, v: f64) -> io::Result<()> {
    if let Some(text) = non_finite_text(v) {
        out.extend_from_slice(text);
        return Ok(());
    }
    let a = v.abs();
    if a != 0.0 && !(1e-5..1e16).contains(&a) {
        write!(out, "{v:e}")
    } else {
        write!(out, "{v}")
    }
}

fn put_f32(out: &mut Vec<u8>, v: f32) -> io::Result<()> {
    if let Some(text) = non_finite_text(f64::from(v)) {
        out.extend_from_slice(text);
        return Ok(());
    }
    let a = v.abs();
    if a != 0.0 && !(1e-5..1e16).contains(&a) {
        write!(out, "{v:e}")
    } else {
        write!(out, "{v}")
    }
}

fn put_ascii_value(out: &mut Vec<u8>, data: &ColumnData, i: usize) -> io::Result<()> {
    match data {
        ColumnData::I8(v) => v.get(i).map_or(Ok(()), |x| write!(out, "{x}")),
        ColumnData::U8(v) => v.get(i).map_or(Ok(()), |x| write!(out, "{x}")),
        ColumnData::I16(v) => v.get(i).map_or(Ok(()), |x| write!(out, "{x}")),
        ColumnData::U16(v) => v.get(i).map_or(Ok(()), |x| write!(out, "{x}")),
        ColumnData::I32(v) => v.get(i).map_or(Ok(()), |x| write!(out, "{x}")),
        ColumnData::U32(v) => v.get(i).map_or(Ok(()), |x| write!(out, "{x}")),
        ColumnData::F32(v) => v.get(i).map_or(Ok(()), |x| put_f32(out, *x)),
        ColumnData::F64(v) => v.get(i).map_or(Ok(()), |x| put_f64(out, *x)),
    }
}

#[inline]
fn put_binary_value(out: &mut Vec<u8>, data: &ColumnData, i: usize, big: bool) {
    match data {
        ColumnData::I8(v) => v.get(i).map(|x| x.put(out, big)),
        ColumnData::U8(v) => v.get(i).map(|x| x.put(out, big)),
        ColumnData::I16(v) => v.get(i).map(|x| x.put(out, big)),
        ColumnData::U16(v) => v.get(i).map(|x| x.put(out, big)),
        ColumnData::I32(v) => v.get(i).map(|x| x.put(out, big)),
        ColumnData::U32(v) => v.get(i).map(|x| x.put(out, big)),
        ColumnData::F32(v) => v.get(i).map(|x| x.put(out, big)),
        ColumnData::F64(v) => v.get(i).map(|x| x.put(out, big)),
    };
}

/// Writes a validated cloud.
fn write_unchecked<W: Write + ?Sized>(
    w: &mut W,
    cloud: &PlyCloud,
    encoding: Encoding,
) -> io::Result<()> {
    let mut buf: Vec<u8> = Vec::with_capacity(WRITE_CHUNK + 4096);
    let pos_name = if cloud.position_type == ScalarType::F32 {
        "float"
    } else {
        "double"
    };
    writeln!(buf, "ply\nformat {encoding} 1.0")?;
    writeln!(buf, "element vertex {}", cloud.positions.len())?;
    for axis in ["x", "y", "z"] {
        writeln!(buf, "property {pos_name} {axis}")?;
    }
    for col in &cloud.columns {
        writeln!(buf, "property {} {}", col.data.scalar_type(), col.name)?;
    }
    if let Some(faces) = &cloud.faces {
        writeln!(buf, "element face {}", faces.len())?;
        writeln!(buf, "property list uchar int vertex_indices")?;
    }
    writeln!(buf, "end_header")?;

    let f32_positions = cloud.position_type == ScalarType::F32;
    let big = encoding == Encoding::BinaryBigEndian;
    for (i, p) in cloud.positions.iter().enumerate() {
        if encoding == Encoding::Ascii {
            for (k, &v) in p.iter().enumerate() {
                if k > 0 {
                    buf.push(b' ');
                }
                if f32_positions {
                    put_f32(&mut buf, v as f32)?;
                } else {
                    put_f64(&mut buf, v)?;
                }
            }
            for col in &cloud.columns {
                buf.push(b' ');
                put_ascii_value(&mut buf, &col.data, i)?;
            }
            buf.push(b'\n');
        } else {
            for &v in p {
                if f32_positions {
                    (v as f32).put(&mut buf, big);
                } else {
                    v.put(&mut buf, big);
                }
            }
            for col in &cloud.columns {
                put_binary_value(&mut buf, &col.data, i, big);
            }
        }
        if buf.len() >= WRITE_CHUNK {
            w.write_all(&buf)?;
            buf.clear();
        }
    }
    if let Some(faces) = &cloud.faces {
        for tri in faces {
            if encoding == Encoding::Ascii {
                writeln!(buf, "3 {} {} {}", tri[0], tri[1], tri[2])?;
            } else {
                buf.push(3);
                for &v in tri {
                    // Validated: v <= i32::MAX.
                    (v as i32).put(&mut buf, big);
                }
            }
            if buf.len() >= WRITE_CHUNK {
                w.write_all(&buf)?;
                buf.clear();
            }
        }
    }
    w.write_all(&buf)?;
    w.flush()
}

// ---------------------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------------------

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::io::Cursor;

    macro_rules! fixture {
        ($name:literal) => {
            (
                $name,
                include_bytes!(concat!("../../tests/fixtures/ply/", $name)).as_slice(),
            )
        };
    }

    const WITH_FACES: ReadOptions = ReadOptions { want_faces: true };
    const NO_FACES: ReadOptions = ReadOptions { want_faces: false };

    /// Reads `bytes` as a file of known size (counts checked against it).
    fn read_sized(name: &str, bytes: &[u8], opts: &ReadOptions) -> Result<PlyCloud, PlyError> {
        read_impl(
            Cursor::new(bytes),
            Path::new(name),
            opts,
            Some(bytes.len() as u64),
        )
    }

    /// Reads `bytes` as a stream of unknown size.
    fn read_stream(name: &str, bytes: &[u8], opts: &ReadOptions) -> Result<PlyCloud, PlyError> {
        read_ply_from(Cursor::new(bytes), Path::new(name), opts)
    }

    /// Reads both ways, checks they agree, returns the sized result.
    fn read_both((name, bytes): (&str, &[u8]), opts: &ReadOptions) -> Result<PlyCloud, PlyError> {
        let sized = read_sized(name, bytes, opts);
        let stream = read_stream(name, bytes, opts);
        match (&sized, &stream) {
            // Compared through `Debug` so that NaN matches NaN (and -0.0 still differs from 0.0).
            (Ok(a), Ok(b)) => assert_eq!(format!("{a:?}"), format!("{b:?}")),
            (Err(_), Err(_)) => {}
            _ => panic!("sized and stream reads disagree: {sized:?} vs {stream:?}"),
        }
        sized
    }

    fn err_text(r: Result<PlyCloud, PlyError>) -> (PlyError, String) {
        let e = r.expect_err("expected an error");
        let s = e.to_string();
        (e, s)
    }

    fn write_to_vec(cloud: &PlyCloud, enc: Encoding) -> Vec<u8> {
        let mut v = Vec::new();
        write_ply_to(&mut v, cloud, enc).unwrap();
        v
    }

    fn f32s(v: &[f32]) -> Vec<[f64; 3]> {
        v.chunks(3)
            .map(|c| [f64::from(c[0]), f64::from(c[1]), f64::from(c[2])])
            .collect()
    }

    // ----- valid fixtures ----------------------------------------------------------

    #[test]
    fn ascii_with_obj_info_and_range_grid() {
        let c = read_both(fixture!("range_grid_small.ply"), &NO_FACES).unwrap();
        assert_eq!(c.encoding, Encoding::Ascii);
        assert_eq!(c.position_type, ScalarType::F32);
        assert!(c.columns.is_empty());
        assert_eq!(c.faces, None);
        assert_eq!(
            c.positions,
            f32s(&[
                -0.06325, 0.0359793, 0.0420873, -0.06275, 0.0360343, 0.0425949, 0.5, -1.25, 3.0,
                1e-3, 250.0, -0.0
            ])
        );
        assert!(c.positions[3][2].is_sign_negative());
        assert!(
            c.ignored.contains(&"range_grid: 6 elements".to_string()),
            "{:?}",
            c.ignored
        );
        assert!(c
            .ignored
            .contains(&"obj_info: 3 header lines not kept".to_string()));
        assert!(c
            .ignored
            .contains(&"comment: 1 header lines not kept".to_string()));
        // Asking for faces when there is no face element is not an error.
        assert_eq!(
            read_both(fixture!("range_grid_small.ply"), &WITH_FACES)
                .unwrap()
                .faces,
            None
        );
    }

    #[test]
    fn big_endian_doubles_and_colour() {
        let c = read_both(fixture!("be_double_color.ply"), &NO_FACES).unwrap();
        assert_eq!(c.encoding, Encoding::BinaryBigEndian);
        assert_eq!(c.position_type, ScalarType::F64);
        let expect = [
            [0.1, -2.5, 1e300],
            [5e-324, -0.0, 123456.789],
            [f64::MAX, f64::MIN_POSITIVE, -1.0],
        ];
        for (a, b) in c.positions.iter().zip(&expect) {
            for k in 0..3 {
                assert_eq!(a[k].to_bits(), b[k].to_bits());
            }
        }
        let names: Vec<&str> = c.columns.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["red", "green", "blue"]);
        assert_eq!(
            c.column("red").unwrap().data,
            ColumnData::U8(vec![255, 1, 10])
        );
        assert_eq!(
            c.column("green").unwrap().data,
            ColumnData::U8(vec![0, 2, 20])
        );
        assert_eq!(
            c.column("blue").unwrap().data,
            ColumnData::U8(vec![17, 3, 30])
        );
        assert!(c
            .ignored
            .contains(&"comment: 1 header lines not kept".to_string()));
    }

    #[test]
    fn ascii_mesh_faces() {
        let c = read_both(fixture!("mesh_faces.ply"), &WITH_FACES).unwrap();
        assert_eq!(c.positions.len(), 5);
        assert_eq!(
            c.faces,
            Some(vec![[0, 1, 4], [0, 1, 2], [0, 2, 3], [3, 2, 4]])
        );
        assert_eq!(
            c.column("confidence").unwrap().data,
            ColumnData::F32(vec![0.85, 0.9, 0.4, 1.0, 0.7])
        );
        assert_eq!(
            c.column("intensity").unwrap().data,
            ColumnData::F32(vec![0.5, 0.5, 0.5, 0.25, 0.5])
        );
        assert!(
            !c.ignored.iter().any(|s| s.starts_with("face")),
            "{:?}",
            c.ignored
        );

        let c = read_both(fixture!("mesh_faces.ply"), &NO_FACES).unwrap();
        assert_eq!(c.faces, None);
        assert!(c.ignored.contains(&"face: 3 elements".to_string()));
    }

    #[test]
    fn little_endian_mesh_with_aliases_and_vertex_index() {
        let c = read_both(fixture!("mesh_le_uint.ply"), &WITH_FACES).unwrap();
        assert_eq!(c.encoding, Encoding::BinaryLittleEndian);
        assert_eq!(c.position_type, ScalarType::F32);
        assert_eq!(c.positions[3], [0.0, 1.0, 0.5]);
        assert_eq!(
            c.column("label").unwrap().data,
            ColumnData::I16(vec![-7, 0, 300, -32768])
        );
        assert_eq!(c.faces, Some(vec![[0, 1, 2], [0, 1, 2], [0, 2, 3]]));
        assert!(c
            .ignored
            .contains(&"face: property 'flags' dropped".to_string()));
    }

    // ----- broken fixtures ---------------------------------------------------------

    #[test]
    fn header_without_end_header() {
        let (e, s) = err_text(read_both(fixture!("header_only.ply"), &NO_FACES));
        assert!(matches!(e, PlyError::Header { line: 7, .. }), "{e:?}");
        assert!(
            s.contains("header_only.ply") && s.contains("end_header"),
            "{s}"
        );
    }

    #[test]
    fn truncated_ascii_vertex_count() {
        let (e, s) = err_text(read_both(fixture!("wrong_count.ply"), &NO_FACES));
        assert!(
            matches!(&e, PlyError::Payload { element, at: PayloadPos::Line(11), .. } if element == "vertex"),
            "{e:?}"
        );
        assert!(
            s.contains("wrong_count.ply") && s.contains("declares 5") && s.contains("only 3"),
            "{s}"
        );
    }

    #[test]
    fn truncated_binary_names_record_and_property() {
        let (name, bytes) = fixture!("truncated_binary.ply");
        // Known size: rejected up front, before any record is read.
        let (e, s) = err_text(read_sized(name, bytes, &NO_FACES));
        assert!(
            matches!(&e, PlyError::CountExceedsFile { count: 4, needed: 48, available: 30, element, .. } if element == "vertex"),
            "{e:?}"
        );
        assert!(
            s.contains("truncated_binary.ply") && s.contains("only 30 bytes"),
            "{s}"
        );
        // Stream: found while reading, with the record and property.
        let (e, s) = err_text(read_stream(name, bytes, &NO_FACES));
        assert!(
            matches!(&e, PlyError::Payload { at: PayloadPos::Record(2), property: Some(p), .. } if p == "y"),
            "{e:?}"
        );
        assert!(
            s.contains("end of file") && s.contains("record index 2") && s.contains("property 'y'"),
            "{s}"
        );
    }

    #[test]
    fn missing_z() {
        let (e, s) = err_text(read_both(fixture!("missing_z.ply"), &NO_FACES));
        assert!(
            matches!(&e, PlyError::MissingXyz { missing, .. } if missing == "z"),
            "{e:?}"
        );
        assert!(
            s.contains("missing_z.ply") && s.contains("property z"),
            "{s}"
        );
    }

    #[test]
    fn x_as_int() {
        let (e, s) = err_text(read_both(fixture!("x_int.ply"), &NO_FACES));
        assert!(
            matches!(&e, PlyError::PositionType { property, found, .. } if property == "x" && found == "int"),
            "{e:?}"
        );
        assert!(s.contains("float or double"), "{s}");
    }

    #[test]
    fn huge_vertex_count_ascii() {
        let (name, bytes) = fixture!("huge_count.ply");
        let (e, s) = err_text(read_sized(name, bytes, &NO_FACES));
        assert!(
            matches!(&e, PlyError::CountExceedsFile { count: 1_000_000_000_000, element, .. } if element == "vertex"),
            "{e:?}"
        );
        assert!(s.contains("1000000000000"), "{s}");
        // Without a known size the reader runs out of lines instead.
        let (e, s) = err_text(read_stream(name, bytes, &NO_FACES));
        assert!(matches!(e, PlyError::Payload { .. }), "{e:?}");
        assert!(s.contains("end of file") && s.contains("only 2"), "{s}");
    }

    #[test]
    fn huge_vertex_count_binary() {
        let (name, bytes) = fixture!("huge_count_binary.ply");
        let (e, _) = err_text(read_sized(name, bytes, &NO_FACES));
        assert!(
            matches!(
                e,
                PlyError::CountExceedsFile {
                    needed: 12_000_000_000_000,
                    available: 24,
                    ..
                }
            ),
            "{e:?}"
        );
        let (e, s) = err_text(read_stream(name, bytes, &NO_FACES));
        assert!(
            matches!(&e, PlyError::Payload { at: PayloadPos::Record(2), property: Some(p), .. } if p == "x"),
            "{e:?}"
        );
        assert!(s.contains("end of file"), "{s}");
    }

    #[test]
    fn list_of_255_in_truncated_binary() {
        for opts in [NO_FACES, WITH_FACES] {
            let (e, s) = err_text(read_both(fixture!("list255_truncated.ply"), &opts));
            assert!(
                matches!(&e, PlyError::Payload { element, at: PayloadPos::Record(0), property: Some(p), .. }
                    if element == "face" && p == "vertex_indices"),
                "{e:?}"
            );
            assert!(
                s.contains(
                    "end of file in its 'list uchar int' value: the list declares 255 \
                     entries, but the file ends after 10"
                ),
                "{s}"
            );
        }
    }

    #[test]
    fn binary_list_errors_name_the_list_and_its_length() {
        let head = format!(
            "ply\nformat binary_big_endian 1.0\nelement vertex 1\n{XYZ}\
             property list int short s\nproperty uchar q\nend_header\n"
        );
        let record = |len: i32, items: &[i16], q: Option<u8>| {
            let mut b = head.clone().into_bytes();
            for v in [1f32, 2.0, 3.0] {
                b.extend(v.to_be_bytes());
            }
            b.extend(len.to_be_bytes());
            for i in items {
                b.extend(i.to_be_bytes());
            }
            b.extend(q);
            b
        };
        let check = |bytes: Vec<u8>, property: &str, needle: &str| {
            // (With the size known, a record shorter than its fixed part is refused up front.)
            assert!(read_sized("list.ply", &bytes, &NO_FACES).is_err());
            let (e, s) = err_text(read_stream("list.ply", &bytes, &NO_FACES));
            assert!(
                matches!(&e, PlyError::Payload { at: PayloadPos::Record(0), property: Some(p), .. } if p == property),
                "{e:?}"
            );
            assert!(s.contains(needle), "{s}");
        };
        // Cut inside the list, which is not the last property.
        check(
            record(5, &[7], None),
            "s",
            "in its 'list int short' value: the list declares 5 entries, but the file ends after 1",
        );
        // Cut inside the length itself.
        let mut short = record(1, &[], None);
        short.truncate(short.len() - 2);
        check(short, "s", "while reading its 'list int short' value");
        // The list complete, the scalar after it missing.
        check(
            record(2, &[7, 8], None),
            "q",
            "while reading its 'uchar' value",
        );
        // A negative length.
        check(record(-2, &[7, 8], Some(1)), "s", "negative");
        assert!(read_both(("list.ply", &record(2, &[7, 8], Some(1))), &NO_FACES).is_ok());
    }

    #[test]
    fn list_of_255_in_truncated_ascii() {
        let fixture = fixture!("list255_truncated_ascii.ply");
        let (e, s) = err_text(read_both(fixture, &WITH_FACES));
        assert!(
            matches!(&e, PlyError::Payload { element, at: PayloadPos::Line(13), property: Some(p), .. }
                if element == "face" && p == "vertex_indices"),
            "{e:?}"
        );
        assert!(s.contains("255 entries") && s.contains("only 3"), "{s}");
        // Skipped, the face lines are only counted: the missing second face is still found.
        let (e, s) = err_text(read_both(fixture, &NO_FACES));
        assert!(
            matches!(&e, PlyError::Payload { element, at: PayloadPos::Line(14), property: None, .. }
                if element == "face"),
            "{e:?}"
        );
        assert!(
            s.contains("end of file") && s.contains("declares 2 'face'") && s.contains("only 1"),
            "{s}"
        );
    }

    #[test]
    fn garbage_bytes() {
        let (e, s) = err_text(read_both(fixture!("garbage.bin"), &NO_FACES));
        assert!(matches!(e, PlyError::Header { line: 1, .. }), "{e:?}");
        assert!(s.contains("not a PLY file"), "{s}");
    }

    #[test]
    fn garbage_payload() {
        let (e, s) = err_text(read_both(fixture!("garbage_payload.ply"), &NO_FACES));
        assert!(
            matches!(&e, PlyError::Payload { element, at: PayloadPos::Line(8), .. } if element == "vertex"),
            "{e:?}"
        );
        assert!(s.contains("garbage_payload.ply"), "{s}");
    }

    #[test]
    fn face_index_out_of_range() {
        let (e, s) = err_text(read_both(fixture!("face_out_of_range.ply"), &WITH_FACES));
        assert!(
            matches!(&e, PlyError::Payload { element, at: PayloadPos::Line(13), .. } if element == "face"),
            "{e:?}"
        );
        assert!(s.contains("vertex index 7 out of range"), "{s}");
        // Not requested: the face element is skipped without looking at indices.
        assert!(read_both(fixture!("face_out_of_range.ply"), &NO_FACES).is_ok());
    }

    // ----- inline malformed inputs ----------------------------------------------------

    fn read_str(s: &str, opts: &ReadOptions) -> Result<PlyCloud, PlyError> {
        read_both(("inline.ply", s.as_bytes()), opts)
    }

    const XYZ: &str = "property float x\nproperty float y\nproperty float z\n";

    #[test]
    fn header_errors_are_specific() {
        let cases: &[(&str, &str)] = &[
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float128 x\nend_header\n", "unknown property type 'float128'"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float x\nend_header\n", "declared twice"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nelement vertex 1\nend_header\n", "element 'vertex' declared twice"),
            ("ply\nformat ascii 1.0\nproperty float x\nend_header\n", "before any element"),
            ("ply\nelement vertex 1\nproperty float x\nend_header\n", "no 'format' line"),
            ("ply\nformat ascii 2\nend_header\n", "invalid format version"),
            ("ply\nformat binary_middle_endian 1.0\nend_header\n", "unknown format"),
            ("ply\nformat ascii 1.0\nelement vertex -3\nend_header\n", "non-negative integer"),
            ("ply\nformat ascii 1.0\nelement vertex 99999999999999999999999\nend_header\n", "non-negative integer"),
            ("ply\nformat ascii 1.0\nelement face 1\nproperty list float int vertex_indices\nend_header\n", "integer type"),
            ("ply\nformat ascii 1.0\nelement face 1\nproperty list uchar vertex_indices\nend_header\n", "malformed property line"),
            ("ply\nformat ascii 1.0\nfoo bar\nend_header\n", "unknown header keyword 'foo'"),
            ("ply\nformat ascii 1.0\nformat ascii 1.0\nend_header\n", "second 'format'"),
            ("plyx\nformat ascii 1.0\nend_header\n", "not a PLY file"),
            ("", "not a PLY file"),
        ];
        for (text, needle) in cases {
            let (e, s) = err_text(read_str(text, &NO_FACES));
            assert!(matches!(e, PlyError::Header { .. }), "{text:?}: {e:?}");
            assert!(s.contains(needle), "{text:?}: {s}");
        }
    }

    #[test]
    fn long_header_line_is_rejected_without_reading_everything() {
        let mut bytes = b"ply\nformat ascii 1.0\ncomment ".to_vec();
        bytes.resize(bytes.len() + 3 * MAX_HEADER_LINE, b'a');
        let (_, s) = err_text(read_str(std::str::from_utf8(&bytes).unwrap(), &NO_FACES));
        assert!(s.contains("header line longer than"), "{s}");
    }

    #[test]
    fn vertex_errors() {
        let no_vertex = format!("ply\nformat ascii 1.0\nelement point 1\n{XYZ}end_header\n0 0 0\n");
        assert!(matches!(
            read_str(&no_vertex, &NO_FACES),
            Err(PlyError::MissingVertex { .. })
        ));

        let only_x = "ply\nformat ascii 1.0\nelement vertex 0\nproperty double x\nend_header\n";
        let (e, _) = err_text(read_str(only_x, &NO_FACES));
        assert!(
            matches!(&e, PlyError::MissingXyz { missing, .. } if missing == "y, z"),
            "{e:?}"
        );

        let x_list = "ply\nformat ascii 1.0\nelement vertex 0\nproperty list uchar float x\n\
                      property float y\nproperty float z\nend_header\n";
        let (e, _) = err_text(read_str(x_list, &NO_FACES));
        assert!(
            matches!(&e, PlyError::PositionType { found, .. } if found == "list uchar float"),
            "{e:?}"
        );
    }

    #[test]
    fn ascii_payload_errors_name_the_property() {
        let base = format!(
            "ply\nformat ascii 1.0\nelement vertex 2\n{XYZ}property uchar red\nend_header\n"
        );
        let cases: &[(&str, Option<&str>, &str)] = &[
            (
                "0 0 0 1\n0.0 0.0 0\n",
                Some("red"),
                "line ends before property 'red' (uchar) (expected 4 values",
            ),
            ("0 0 0 1\n0 0 0 1 2\n", None, "unexpected extra value '2'"),
            (
                "0 0 0 1\n0 abc 0 1\n",
                Some("y"),
                "'abc' is not a valid float",
            ),
            (
                "0 0 0 1\n0 0 0 256\n",
                Some("red"),
                "'256' is not a valid uchar",
            ),
            (
                "0 0 0 1\n0 0 0 -1\n",
                Some("red"),
                "'-1' is not a valid uchar value (out of range 0 to 255)",
            ),
            (
                "0 0 0 1\n0 0 0 99999999999999999999\n",
                Some("red"),
                "out of range 0 to 255",
            ),
            (
                "0 0 0 1\n0 0 0 1.0\n",
                Some("red"),
                "'1.0' is not a valid uchar",
            ),
            (
                "0 0 0 1\n0 0 0 0x1\n",
                Some("red"),
                "'0x1' is not a valid uchar",
            ),
            (
                "0 0 0 1\n0 0 nano 1\n",
                Some("z"),
                "'nano' is not a valid float",
            ),
            ("0 0 0 1\n0 0 . 1\n", Some("z"), "'.' is not a valid float"),
            (
                "0 0 0 1\n0 0 1e 1\n",
                Some("z"),
                "'1e' is not a valid float",
            ),
            (
                "0 0 0 1\n0 0 1,5 1\n",
                Some("z"),
                "'1,5' is not a valid float",
            ),
        ];
        for (payload, prop, needle) in cases {
            let text = format!("{base}{payload}");
            let (e, s) = err_text(read_str(&text, &NO_FACES));
            match &e {
                PlyError::Payload {
                    at: PayloadPos::Line(10),
                    property,
                    ..
                } => {
                    assert_eq!(property.as_deref(), *prop, "{s}")
                }
                other => panic!("{payload:?}: {other:?}"),
            }
            assert!(s.contains(needle), "{payload:?}: {s}");
        }
    }

    #[test]
    fn ascii_reads_rust_number_syntax() {
        let text = format!(
            "ply\nformat ascii 1.0\nelement vertex 4\n{XYZ}property double w\nproperty uchar red\n\
             property short s\nend_header\n\
             0 .5 nan 5. +1 -0\n\
             -inf inf infinity -Infinity 255 +32767\n\
             NaN -nan +1.0 1E+3 -0 -32768\n\
             \t-.5e-3   +.25 INF nan 007 -00 \r\n"
        );
        let c = read_str(&text, &NO_FACES).unwrap();
        let inf = f64::INFINITY;
        let p = &c.positions;
        assert_eq!(p[0][..2], [0.0, 0.5]);
        assert!(p[0][2].is_nan());
        assert_eq!(p[1], [-inf, inf, inf]);
        assert!(p[2][0].is_nan() && p[2][1].is_nan());
        assert_eq!(p[2][2], 1.0);
        assert_eq!(p[3], [f64::from(-0.5e-3f32), 0.25, inf]);
        match &c.column("w").unwrap().data {
            ColumnData::F64(w) => {
                assert_eq!(w[..3], [5.0, -inf, 1000.0]);
                assert!(w[3].is_nan());
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(
            c.column("red").unwrap().data,
            ColumnData::U8(vec![1, 255, 0, 7])
        );
        assert_eq!(
            c.column("s").unwrap().data,
            ColumnData::I16(vec![0, 32767, -32768, 0])
        );
        // The example of the module documentation.
        let c = read_str(
            &format!("ply\nformat ascii 1.0\nelement vertex 1\n{XYZ}end_header\n0 .5 nan\n"),
            &NO_FACES,
        )
        .unwrap();
        assert_eq!(c.positions[0][1], 0.5);
        assert!(c.positions[0][2].is_nan());
    }

    #[test]
    fn ascii_list_lengths_follow_the_count_type() {
        let head = format!("ply\nformat ascii 1.0\nelement vertex 3\n{XYZ}");
        let verts = "0 0 0\n1 0 0\n0 1 0\n";
        let face = |list: &str, line: &str| {
            format!(
                "{head}element face 1\nproperty {list} vertex_indices\nend_header\n{verts}{line}\n"
            )
        };
        let ok = read_str(&face("list uchar int", "+3 0 +1 2"), &WITH_FACES).unwrap();
        assert_eq!(ok.faces, Some(vec![[0, 1, 2]]));
        let ok = read_str(&face("list char ushort", "4 0 1 2 0"), &WITH_FACES).unwrap();
        assert_eq!(ok.faces, Some(vec![[0, 1, 2], [0, 2, 0]]));
        let cases = [
            (
                "list uchar int",
                "256 0 1 2",
                "list length: '256' is not a valid uchar value (out of range 0 to 255)",
            ),
            (
                "list char int",
                "128 0 1 2",
                "list length: '128' is not a valid char value (out of range -128 to 127)",
            ),
            (
                "list int int",
                "-1 0 1 2",
                "list length '-1' is not a non-negative integer",
            ),
            (
                "list uchar int",
                "three 0 1 2",
                "list length: 'three' is not a valid uchar value",
            ),
            (
                "list uint int",
                "4294967295 0 1 2",
                "list declares 4294967295 entries, but the line has only 3",
            ),
            (
                "list uchar int",
                "3 0 x 2",
                "list entry 1: 'x' is not a valid int value",
            ),
            (
                "list uchar uchar",
                "3 0 1 300",
                "list entry 2: '300' is not a valid uchar value (out of range 0 to 255)",
            ),
            (
                "list uchar int",
                "3 0 1 2 0",
                "unexpected extra value '0' after the last property",
            ),
        ];
        for (list, line, needle) in cases {
            let (e, s) = err_text(read_str(&face(list, line), &WITH_FACES));
            assert!(
                matches!(&e, PlyError::Payload { element, at: PayloadPos::Line(13), .. } if element == "face"),
                "{line}: {e:?}"
            );
            assert!(s.contains(needle), "{line}: {s}");
            // Not requested: the line is only counted.
            assert!(read_str(&face(list, line), &NO_FACES).is_ok(), "{line}");
        }
    }

    /// Reads through a `BufReader` with a tiny buffer, so that lines straddle refills.
    fn read_small_buffer(bytes: &[u8], opts: &ReadOptions) -> Result<PlyCloud, PlyError> {
        read_ply_from(
            BufReader::with_capacity(5, Cursor::new(bytes)),
            Path::new("small.ply"),
            opts,
        )
    }

    #[test]
    fn skipped_ascii_elements_are_counted_not_parsed() {
        let head =
            "ply\nformat ascii 1.0\nelement range_grid 3\nproperty list uchar int vertex_indices\n\
                    element vertex 2\nproperty float x\nproperty float y\nproperty float z\n\
                    element extra 2\nproperty int a\nend_header\n";
        // Skipped lines are not tokenised, so their content does not matter.
        let text = format!("{head}1 0\nnot numbers at all\n\n1 2 3\n4 5 6\n7\n8 9");
        let c = read_str(&text, &NO_FACES).unwrap();
        assert_eq!(c.positions, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        assert_eq!(
            c.ignored,
            ["range_grid: 3 elements", "extra: 2 elements"].map(String::from)
        );
        assert_eq!(
            format!(
                "{:?}",
                read_small_buffer(text.as_bytes(), &NO_FACES).unwrap()
            ),
            format!("{c:?}")
        );
        // Line numbers continue correctly after a skipped element.
        let text = format!("{head}1 0\n\n\n1 2 3\n4 5 x\n7\n8\n");
        for r in [
            read_str(&text, &NO_FACES),
            read_small_buffer(text.as_bytes(), &NO_FACES),
        ] {
            let (e, s) = err_text(r);
            assert!(
                matches!(&e, PlyError::Payload { element, at: PayloadPos::Line(16), property: Some(p), .. }
                    if element == "vertex" && p == "z"),
                "{e:?}"
            );
            assert!(s.contains("'x' is not a valid float"), "{s}");
        }
        // Truncation of a skipped element is found, also of the last one (in a stream: with a
        // known size these counts are already rejected before reading).
        for (payload, element, line, found) in [
            ("1 0\n", "range_grid", 13, 1),
            ("1 0\n\n\n1 2 3\n4 5 6\n7", "extra", 18, 1),
            ("1 0\n\n\n1 2 3\n4 5 6\n", "extra", 17, 0),
        ] {
            let text = format!("{head}{payload}");
            for r in [
                read_stream("inline.ply", text.as_bytes(), &NO_FACES),
                read_small_buffer(text.as_bytes(), &NO_FACES),
            ] {
                let (e, s) = err_text(r);
                assert!(
                    matches!(&e, PlyError::Payload { element: el, at: PayloadPos::Line(l), property: None, .. }
                        if el == element && *l == line),
                    "{payload:?}: {e:?}"
                );
                assert!(
                    s.contains("end of file") && s.contains(&format!("only {found} were")),
                    "{payload:?}: {s}"
                );
            }
        }
        // Every fixture reads the same through a tiny buffer.
        for (name, bytes) in [
            fixture!("range_grid_small.ply"),
            fixture!("mesh_faces.ply"),
            fixture!("list255_truncated_ascii.ply"),
            fixture!("wrong_count.ply"),
            fixture!("face_out_of_range.ply"),
            fixture!("garbage_payload.ply"),
        ] {
            for opts in [NO_FACES, WITH_FACES] {
                let small = read_small_buffer(bytes, &opts);
                let normal = read_ply_from(Cursor::new(bytes), Path::new("small.ply"), &opts);
                assert_eq!(format!("{small:?}"), format!("{normal:?}"), "{name}");
            }
        }
    }

    #[test]
    fn ascii_line_length_limit_in_read_and_skipped_elements() {
        let head = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
                    property float z\nelement range_grid 1\nproperty list uchar int vertex_indices\n\
                    end_header\n";
        // `1 2 3` padded with spaces to `len` bytes, newline excluded.
        let padded = |len: usize| format!("1 2 3{}", " ".repeat(len - 5));
        for (vertex, grid, ok, element) in [
            (MAX_ASCII_LINE, MAX_ASCII_LINE, true, ""),
            (MAX_ASCII_LINE + 1, 5, false, "vertex"),
            (5, MAX_ASCII_LINE + 1, false, "range_grid"),
        ] {
            let text = format!("{head}{}\n{}\n", padded(vertex), padded(grid));
            let bytes = text.as_bytes();
            for r in [
                read_sized("long.ply", bytes, &NO_FACES),
                read_stream("long.ply", bytes, &NO_FACES),
                read_ply_from(
                    BufReader::with_capacity(4096, Cursor::new(bytes)),
                    Path::new("long.ply"),
                    &NO_FACES,
                ),
            ] {
                if ok {
                    assert_eq!(r.unwrap().positions, vec![[1.0, 2.0, 3.0]]);
                } else {
                    let (e, s) = err_text(r);
                    assert!(
                        matches!(&e, PlyError::Payload { element: el, at: PayloadPos::Line(l), .. }
                            if el == element && *l == if element == "vertex" { 10 } else { 11 }),
                        "{e:?}"
                    );
                    assert!(s.contains("line longer than"), "{s}");
                }
            }
        }
        // A skipped last line without a newline is limited too.
        let text = format!("{head}1 2 3\n{}", padded(MAX_ASCII_LINE + 1));
        let (_, s) = err_text(read_stream("long.ply", text.as_bytes(), &NO_FACES));
        assert!(s.contains("line longer than"), "{s}");
    }

    #[test]
    fn face_errors() {
        let head = format!("ply\nformat ascii 1.0\nelement vertex 3\n{XYZ}");
        let verts = "0 0 0\n1 0 0\n0 1 0\n";
        let negative = format!("{head}element face 1\nproperty list uchar int vertex_indices\nend_header\n{verts}3 0 -1 2\n");
        let (_, s) = err_text(read_str(&negative, &WITH_FACES));
        assert!(
            s.contains("negative vertex index -1") && s.contains("property 'vertex_indices'"),
            "{s}"
        );

        let no_list = format!("{head}element face 1\nproperty uchar n\nend_header\n{verts}3\n");
        let (e, s) = err_text(read_str(&no_list, &WITH_FACES));
        assert!(matches!(e, PlyError::Header { line: 7, .. }), "{e:?}");
        assert!(s.contains("vertex_indices"), "{s}");
        assert!(read_str(&no_list, &NO_FACES).is_ok());

        let float_list = format!("{head}element face 1\nproperty list uchar float vertex_indices\nend_header\n{verts}3 0 1 2\n");
        let (_, s) = err_text(read_str(&float_list, &WITH_FACES));
        assert!(s.contains("list of integers"), "{s}");

        let degenerate = format!("{head}element face 2\nproperty list uchar int vertex_indices\nend_header\n{verts}2 0 1\n3 0 1 2\n");
        let c = read_str(&degenerate, &WITH_FACES).unwrap();
        assert_eq!(c.faces, Some(vec![[0, 1, 2]]));
        assert!(c
            .ignored
            .contains(&"face: 1 faces with fewer than 3 vertices dropped".to_string()));
    }

    #[test]
    fn notes_for_dropped_and_trailing_data() {
        let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty list uchar int nbrs\n\
                    property float y\nproperty float z\nproperty int id\nend_header\n1 2 5 6 2 3 -4\nextra line\n";
        let c = read_str(text, &NO_FACES).unwrap();
        assert_eq!(c.positions, vec![[1.0, 2.0, 3.0]]);
        assert_eq!(
            c.columns,
            vec![Column {
                name: "id".into(),
                data: ColumnData::I32(vec![-4])
            }]
        );
        assert!(
            c.ignored
                .contains(&"vertex: list property 'nbrs' dropped".to_string()),
            "{:?}",
            c.ignored
        );
        assert!(
            c.ignored.iter().any(|s| s.contains("trailing data")),
            "{:?}",
            c.ignored
        );

        // Whitespace after the last ASCII record and a missing final newline are fine.
        let ok = format!("ply\nformat ascii 1.0\nelement vertex 1\n{XYZ}end_header\n1 2 3");
        assert_eq!(
            read_str(&ok, &NO_FACES).unwrap().ignored,
            Vec::<String>::new()
        );
        let ok = format!(
            "ply\r\nformat ascii 1.0\r\nelement vertex 1\r\n{}end_header\r\n1 2 3\r\n\r\n",
            XYZ.replace('\n', "\r\n")
        );
        assert_eq!(
            read_str(&ok, &NO_FACES).unwrap().positions,
            vec![[1.0, 2.0, 3.0]]
        );
    }

    #[test]
    fn zero_property_element_with_huge_count_in_binary() {
        let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement marker 4000000000000\n\
                          element vertex 1\nproperty double x\nproperty double y\nproperty double z\nend_header\n"
            .to_vec();
        for v in [1.0f64, 2.0, 3.0] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let c = read_both(("markers.ply", &bytes), &NO_FACES).unwrap();
        assert_eq!(c.positions, vec![[1.0, 2.0, 3.0]]);
        assert!(c
            .ignored
            .contains(&"marker: 4000000000000 elements".to_string()));
    }

    #[test]
    fn mixed_float_and_double_coordinates() {
        let mut bytes = b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty float x\n\
                          property double y\nproperty float z\nend_header\n"
            .to_vec();
        bytes.extend_from_slice(&1.5f32.to_be_bytes());
        bytes.extend_from_slice(&0.1f64.to_be_bytes());
        bytes.extend_from_slice(&(-2.0f32).to_be_bytes());
        let c = read_both(("mixed.ply", &bytes), &NO_FACES).unwrap();
        // The widest type, so that writing back keeps y = 0.1 exactly (found by fuzzing:
        // fuzz/regressions/ply/mixed-float-double-round-trip).
        assert_eq!(c.position_type, ScalarType::F64);
        assert_eq!(c.positions, vec![[1.5, 0.1, -2.0]]);
        for enc in ENCODINGS {
            let back = read_sized("back.ply", &write_to_vec(&c, enc), &NO_FACES).unwrap();
            assert_eq!(back.positions, c.positions, "{enc}");
        }
        // Any one double makes the positions double.
        for (x, y, z) in [("double", "float", "float"), ("float", "float", "double")] {
            let text = format!(
                "ply\nformat ascii 1.0\nelement vertex 1\nproperty {x} x\nproperty {y} y\n\
                 property {z} z\nend_header\n1 2 3\n"
            );
            let c = read_str(&text, &NO_FACES).unwrap();
            assert_eq!(c.position_type, ScalarType::F64, "{x} {y} {z}");
        }
        let all_float =
            format!("ply\nformat ascii 1.0\nelement vertex 1\n{XYZ}end_header\n1 2 3\n");
        assert_eq!(
            read_str(&all_float, &NO_FACES).unwrap().position_type,
            ScalarType::F32
        );
    }

    #[test]
    fn file_entry_points_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.ply");
        let mut cloud = PlyCloud::new(vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], ScalarType::F64);
        cloud.columns.push(Column {
            name: "w".into(),
            data: ColumnData::U16(vec![7, 8]),
        });
        cloud.faces = Some(vec![[0, 1, 1]]);
        write_ply(&path, &cloud, Encoding::BinaryBigEndian).unwrap();
        let back = read_ply(&path, &WITH_FACES).unwrap();
        assert_eq!(back.positions, cloud.positions);
        assert_eq!(back.columns, cloud.columns);
        assert_eq!(back.faces, cloud.faces);
        assert_eq!(back.encoding, Encoding::BinaryBigEndian);

        let missing = dir.path().join("nope.ply");
        let (e, s) = err_text(read_ply(&missing, &NO_FACES));
        assert!(
            matches!(e, PlyError::Io { .. }) && s.contains("nope.ply"),
            "{s}"
        );

        let in_missing_dir = dir.path().join("no_dir").join("x.ply");
        let e = write_ply(&in_missing_dir, &cloud, Encoding::Ascii).unwrap_err();
        assert!(matches!(e, PlyError::Io { .. }), "{e:?}");

        // An invalid cloud leaves the existing file alone.
        let before = std::fs::read(&path).unwrap();
        cloud.columns[0].data = ColumnData::U16(vec![1]);
        let e = write_ply(&path, &cloud, Encoding::Ascii).unwrap_err();
        assert!(matches!(e, PlyError::InvalidCloud { .. }), "{e:?}");
        assert_eq!(std::fs::read(&path).unwrap(), before);
    }

    // ----- writing -----------------------------------------------------------------

    #[test]
    fn write_validation() {
        let base = || {
            let mut c = PlyCloud::new(vec![[0.0; 3]; 2], ScalarType::F32);
            c.columns.push(Column {
                name: "a".into(),
                data: ColumnData::I8(vec![1, 2]),
            });
            c
        };
        let check = |c: PlyCloud, enc: Encoding, needle: &str| {
            let e = write_ply_to(Vec::new(), &c, enc).unwrap_err();
            assert_eq!(e.kind(), ErrorKind::InvalidInput);
            assert!(e.to_string().contains(needle), "{e}");
        };
        let mut c = base();
        c.columns[0].data = ColumnData::I8(vec![1]);
        check(
            c,
            Encoding::BinaryLittleEndian,
            "has 1 values but the cloud has 2",
        );
        for bad in ["", "two words", "tab\there", "é"] {
            let mut c = base();
            c.columns[0].name = bad.into();
            check(c, Encoding::Ascii, "not a valid PLY identifier");
        }
        let mut c = base();
        c.columns[0].name = "y".into();
        check(c, Encoding::Ascii, "clashes");
        let mut c = base();
        c.columns.push(c.columns[0].clone());
        check(c, Encoding::Ascii, "appears twice");
        let mut c = base();
        c.position_type = ScalarType::I32;
        check(c, Encoding::Ascii, "F32 or F64");
        let mut c = base();
        c.positions[1][2] = 1e300;
        check(c, Encoding::BinaryLittleEndian, "does not fit in a float");
        let mut c = base();
        c.faces = Some(vec![[0, 1, 2]]);
        check(c, Encoding::Ascii, "out of range");
    }

    #[test]
    fn ascii_writes_and_reads_back_non_finite_values() {
        let (nan, inf) = (f64::NAN, f64::INFINITY);
        for pt in [ScalarType::F32, ScalarType::F64] {
            let mut c = PlyCloud::new(vec![[nan, inf, -inf], [-nan, 1.5, -0.0]], pt);
            c.columns.push(Column {
                name: "f".into(),
                data: ColumnData::F32(vec![f32::NAN, f32::NEG_INFINITY]),
            });
            c.columns.push(Column {
                name: "d".into(),
                data: ColumnData::F64(vec![inf, -nan]),
            });
            let bytes = write_to_vec(&c, Encoding::Ascii);
            let text = String::from_utf8(bytes.clone()).unwrap();
            assert!(
                text.ends_with("end_header\nnan inf -inf nan inf\nnan 1.5 -0 -inf nan\n"),
                "{text}"
            );
            let back = read_sized("nf.ply", &bytes, &NO_FACES).unwrap();
            let p = &back.positions;
            assert!(p[0][0].is_nan() && p[1][0].is_nan());
            assert_eq!(p[0][1..], [inf, -inf]);
            assert_eq!(
                p[1][1..].iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                [1.5f64.to_bits(), (-0.0f64).to_bits()]
            );
            match (&back.columns[0].data, &back.columns[1].data) {
                (ColumnData::F32(f), ColumnData::F64(d)) => {
                    assert!(f[0].is_nan() && f[1] == f32::NEG_INFINITY);
                    assert!(d[0] == inf && d[1].is_nan());
                }
                other => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn binary_keeps_non_finite_values() {
        let mut c = PlyCloud::new(vec![[f64::NAN, f64::INFINITY, -0.0]], ScalarType::F64);
        c.columns.push(Column {
            name: "v".into(),
            data: ColumnData::F32(vec![f32::NEG_INFINITY]),
        });
        for enc in [Encoding::BinaryLittleEndian, Encoding::BinaryBigEndian] {
            let bytes = write_to_vec(&c, enc);
            let back = read_sized("nf.ply", &bytes, &NO_FACES).unwrap();
            for k in 0..3 {
                assert_eq!(back.positions[0][k].to_bits(), c.positions[0][k].to_bits());
            }
            assert_eq!(back.columns, c.columns);
        }
    }

    #[test]
    fn header_layout_of_written_file() {
        let mut c = PlyCloud::new(vec![[0.5, 1.0, 2.0]], ScalarType::F32);
        c.columns.push(Column {
            name: "intensity".into(),
            data: ColumnData::F64(vec![0.25]),
        });
        c.faces = Some(vec![]);
        let text = String::from_utf8(write_to_vec(&c, Encoding::Ascii)).unwrap();
        assert_eq!(
            text,
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
             property float z\nproperty double intensity\nelement face 0\n\
             property list uchar int vertex_indices\nend_header\n0.5 1 2 0.25\n"
        );
    }

    #[test]
    fn ascii_extreme_floats_round_trip() {
        let vals = [
            f64::MAX,
            f64::MIN,
            f64::MIN_POSITIVE,
            5e-324,
            -0.0,
            0.1,
            1e16,
            9.999999999999998e15,
            1e-5,
            9.99999e-6,
            123456789.123,
            2.0f64.powi(60),
        ];
        let pos: Vec<[f64; 3]> = vals.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        let c = PlyCloud::new(pos.clone(), ScalarType::F64);
        let back = read_sized("x.ply", &write_to_vec(&c, Encoding::Ascii), &NO_FACES).unwrap();
        for (a, b) in back.positions.iter().zip(&pos) {
            for k in 0..3 {
                assert_eq!(a[k].to_bits(), b[k].to_bits(), "{} vs {}", a[k], b[k]);
            }
        }
        let f = [
            f32::MAX,
            f32::MIN,
            f32::MIN_POSITIVE,
            1e-45,
            -0.0,
            0.1,
            3.4e-39,
            1e16,
            16777217.0,
        ];
        let pos: Vec<[f64; 3]> = f
            .chunks(3)
            .map(|c| [c[0].into(), c[1].into(), c[2].into()])
            .collect();
        let c = PlyCloud::new(pos.clone(), ScalarType::F32);
        let back = read_sized("x.ply", &write_to_vec(&c, Encoding::Ascii), &NO_FACES).unwrap();
        for (a, b) in back.positions.iter().zip(&pos) {
            for k in 0..3 {
                assert_eq!(a[k].to_bits(), b[k].to_bits());
            }
        }
    }

    // ----- round trip ----------------------------------------------------------------

    const ENCODINGS: [Encoding; 3] = [
        Encoding::Ascii,
        Encoding::BinaryLittleEndian,
        Encoding::BinaryBigEndian,
    ];

    /// Floats compared by bits, so that -0.0 vs 0.0 differences are caught; with
    /// `any_nan`, any NaN matches any NaN (ASCII keeps neither sign nor payload).
    fn same_f64(a: f64, b: f64, any_nan: bool) -> bool {
        a.to_bits() == b.to_bits() || (any_nan && a.is_nan() && b.is_nan())
    }

    fn same_f32(a: f32, b: f32, any_nan: bool) -> bool {
        a.to_bits() == b.to_bits() || (any_nan && a.is_nan() && b.is_nan())
    }

    /// Columns compared with [`same_f32`] and [`same_f64`].
    fn same_columns(a: &[Column], b: &[Column], any_nan: bool) -> bool {
        a.len() == b.len()
            && a.iter().zip(b).all(|(x, y)| {
                x.name == y.name
                    && match (&x.data, &y.data) {
                        (ColumnData::F32(p), ColumnData::F32(q)) => {
                            p.len() == q.len()
                                && p.iter().zip(q).all(|(&u, &v)| same_f32(u, v, any_nan))
                        }
                        (ColumnData::F64(p), ColumnData::F64(q)) => {
                            p.len() == q.len()
                                && p.iter().zip(q).all(|(&u, &v)| same_f64(u, v, any_nan))
                        }
                        (p, q) => p == q,
                    }
            })
    }

    fn assert_round_trip(cloud: &PlyCloud, enc: Encoding) {
        let bytes = write_to_vec(cloud, enc);
        let opts = ReadOptions {
            want_faces: cloud.faces.is_some(),
        };
        let back = read_sized("rt.ply", &bytes, &opts).unwrap();
        let streamed = read_stream("rt.ply", &bytes, &opts).unwrap();
        assert_eq!(back.encoding, enc);
        assert_eq!(back.position_type, cloud.position_type);
        assert_eq!(back.positions.len(), cloud.positions.len());
        let ascii = enc == Encoding::Ascii;
        // F32 positions pass through f64 -> f32 -> f64 casts, which need not keep a NaN's
        // payload.
        let any_nan_position = ascii || cloud.position_type == ScalarType::F32;
        for (a, b) in back.positions.iter().zip(&cloud.positions) {
            for k in 0..3 {
                assert!(
                    same_f64(a[k], b[k], any_nan_position),
                    "{enc}: {} vs {}",
                    a[k],
                    b[k]
                );
            }
        }
        assert!(
            same_columns(&back.columns, &cloud.columns, ascii),
            "{enc}: {:?} vs {:?}",
            back.columns,
            cloud.columns
        );
        assert_eq!(back.faces, cloud.faces);
        assert!(back.ignored.is_empty(), "{:?}", back.ignored);
        assert!(same_columns(&streamed.columns, &back.columns, false));
        assert_eq!(
            format!("{:?}", streamed.positions),
            format!("{:?}", back.positions)
        );
    }

    #[test]
    fn every_encoding_position_type_and_column_type() {
        for enc in ENCODINGS {
            for pt in [ScalarType::F32, ScalarType::F64] {
                let mut c = PlyCloud::new(
                    vec![[1.5, -0.0, 3.25], [f64::from(f32::MAX), 1e-30, -7.0]],
                    pt,
                );
                for t in ScalarType::ALL {
                    let data = match t {
                        ScalarType::I8 => ColumnData::I8(vec![i8::MIN, i8::MAX]),
                        ScalarType::U8 => ColumnData::U8(vec![0, u8::MAX]),
                        ScalarType::I16 => ColumnData::I16(vec![i16::MIN, i16::MAX]),
                        ScalarType::U16 => ColumnData::U16(vec![0, u16::MAX]),
                        ScalarType::I32 => ColumnData::I32(vec![i32::MIN, i32::MAX]),
                        ScalarType::U32 => ColumnData::U32(vec![0, u32::MAX]),
                        ScalarType::F32 => ColumnData::F32(vec![f32::MIN_POSITIVE, -f32::MAX]),
                        ScalarType::F64 => ColumnData::F64(vec![5e-324, f64::MAX]),
                    };
                    c.columns.push(Column {
                        name: format!("c_{t}"),
                        data,
                    });
                }
                if pt == ScalarType::F32 {
                    c.positions[1][1] = f64::from(1e-30f32);
                }
                assert_round_trip(&c, enc);
                c.faces = Some(vec![[0, 1, 0]]);
                assert_round_trip(&c, enc);
            }
        }
    }

    #[test]
    fn many_columns_spill_past_inline_storage() {
        let n = 3;
        let mut c = PlyCloud::new(vec![[1.0, 2.0, 3.0]; n], ScalarType::F64);
        for k in 0..(INLINE_EXTRAS + 5) {
            let data = if k % 2 == 0 {
                ColumnData::I32((0..n as i32).map(|i| i * 1000 + k as i32).collect())
            } else {
                ColumnData::F64((0..n).map(|i| i as f64 + k as f64 / 8.0).collect())
            };
            c.columns.push(Column {
                name: format!("col{k}"),
                data,
            });
        }
        for enc in ENCODINGS {
            assert_round_trip(&c, enc);
        }
    }

    /// Any f64, NaN (with any sign and payload) and infinities included.
    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            3 => prop::num::f64::POSITIVE
                | prop::num::f64::NEGATIVE
                | prop::num::f64::NORMAL
                | prop::num::f64::SUBNORMAL
                | prop::num::f64::ZERO
                | prop::num::f64::INFINITE
                | prop::num::f64::QUIET_NAN,
            1 => prop::sample::select(vec![
                f64::MAX, f64::MIN, f64::MIN_POSITIVE, 5e-324, -0.0, 1e16, 1e-5,
                f64::NAN, -f64::NAN, f64::INFINITY, f64::NEG_INFINITY,
            ]),
            1 => -1e3..1e3f64,
        ]
    }

    /// Any f32, NaN (with any sign and payload) and infinities included.
    fn any_f32() -> impl Strategy<Value = f32> {
        prop_oneof![
            3 => prop::num::f32::POSITIVE
                | prop::num::f32::NEGATIVE
                | prop::num::f32::NORMAL
                | prop::num::f32::SUBNORMAL
                | prop::num::f32::ZERO
                | prop::num::f32::INFINITE
                | prop::num::f32::QUIET_NAN,
            1 => prop::sample::select(vec![
                f32::MAX, f32::MIN, f32::MIN_POSITIVE, 1e-45, -0.0, 1e16,
                f32::NAN, -f32::NAN, f32::INFINITY, f32::NEG_INFINITY,
            ]),
            1 => -1e3..1e3f32,
        ]
    }

    fn column_data(t: ScalarType, n: usize) -> BoxedStrategy<ColumnData> {
        match t {
            ScalarType::I8 => prop::collection::vec(any::<i8>(), n)
                .prop_map(ColumnData::I8)
                .boxed(),
            ScalarType::U8 => prop::collection::vec(any::<u8>(), n)
                .prop_map(ColumnData::U8)
                .boxed(),
            ScalarType::I16 => prop::collection::vec(any::<i16>(), n)
                .prop_map(ColumnData::I16)
                .boxed(),
            ScalarType::U16 => prop::collection::vec(any::<u16>(), n)
                .prop_map(ColumnData::U16)
                .boxed(),
            ScalarType::I32 => prop::collection::vec(any::<i32>(), n)
                .prop_map(ColumnData::I32)
                .boxed(),
            ScalarType::U32 => prop::collection::vec(any::<u32>(), n)
                .prop_map(ColumnData::U32)
                .boxed(),
            ScalarType::F32 => prop::collection::vec(any_f32(), n)
                .prop_map(ColumnData::F32)
                .boxed(),
            ScalarType::F64 => prop::collection::vec(any_f64(), n)
                .prop_map(ColumnData::F64)
                .boxed(),
        }
    }

    fn cloud_strategy() -> impl Strategy<Value = PlyCloud> {
        (
            0usize..40,
            any::<bool>(),
            prop::collection::vec(prop::sample::select(ScalarType::ALL.to_vec()), 0..5),
        )
            .prop_flat_map(|(n, f32_pos, types)| {
                let positions = if f32_pos {
                    prop::collection::vec(prop::array::uniform3(any_f32()), n)
                        .prop_map(|v| v.into_iter().map(|p| p.map(f64::from)).collect::<Vec<_>>())
                        .boxed()
                } else {
                    prop::collection::vec(prop::array::uniform3(any_f64()), n).boxed()
                };
                let columns: Vec<_> = types
                    .iter()
                    .enumerate()
                    .map(|(k, &t)| {
                        column_data(t, n).prop_map(move |data| Column {
                            name: format!("p{k}_{t}"),
                            data,
                        })
                    })
                    .collect();
                let faces = if n == 0 {
                    Just(None).boxed()
                } else {
                    prop::option::of(prop::collection::vec(
                        prop::array::uniform3(0..n as u32),
                        0..10,
                    ))
                    .boxed()
                };
                (positions, columns, faces).prop_map(move |(positions, columns, faces)| PlyCloud {
                    positions,
                    position_type: if f32_pos {
                        ScalarType::F32
                    } else {
                        ScalarType::F64
                    },
                    columns,
                    encoding: Encoding::Ascii,
                    ignored: Vec::new(),
                    faces,
                })
            })
    }

    proptest! {
        #[test]
        fn prop_round_trip(cloud in cloud_strategy(), e in 0usize..3) {
            assert_round_trip(&cloud, ENCODINGS[e]);
        }

        /// Mutated and truncated files must give `Ok` or `Err`, never a panic or a hang.
        #[test]
        fn prop_mutated_files_never_panic(
            which in 0usize..6,
            edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..6),
            cut in any::<prop::sample::Index>(),
            truncate in any::<bool>(),
        ) {
            let files = [
                fixture!("range_grid_small.ply").1,
                fixture!("be_double_color.ply").1,
                fixture!("mesh_faces.ply").1,
                fixture!("mesh_le_uint.ply").1,
                fixture!("list255_truncated.ply").1,
                fixture!("huge_count_binary.ply").1,
            ];
            let mut bytes = files[which].to_vec();
            for (at, b) in &edits {
                let i = at.index(bytes.len());
                bytes[i] = *b;
            }
            if truncate {
                bytes.truncate(cut.index(bytes.len() + 1));
            }
            let _ = read_sized("fuzz.ply", &bytes, &WITH_FACES);
            let _ = read_stream("fuzz.ply", &bytes, &NO_FACES);
        }

        /// Random (often inconsistent) headers over random payloads: never a panic or a hang.
        #[test]
        fn prop_random_headers_never_panic(
            enc in prop::sample::select(vec!["ascii", "binary_little_endian", "binary_big_endian"]),
            elements in prop::collection::vec(
                (
                    prop::sample::select(vec!["vertex", "face", "range_grid", "vertex"]),
                    prop_oneof![0u64..6, Just(u64::from(u32::MAX)), Just(1_000_000_000_000u64)],
                    prop::collection::vec(
                        (
                            prop::sample::select(vec![
                                "float", "double", "uchar", "int", "float32", "int16", "uint",
                                "list uchar int", "list uint uchar", "list char float",
                                "list int uint", "list float int",
                            ]),
                            prop::sample::select(vec![
                                "x", "y", "z", "red", "vertex_indices", "vertex_index", "n",
                            ]),
                        ),
                        0..6,
                    ),
                ),
                0..4,
            ),
            binary in prop::collection::vec(any::<u8>(), 0..200),
            text in "[0-9 .\n-]{0,200}",
        ) {
            let mut header = format!("ply\nformat {enc} 1.0\n");
            for (name, count, props) in &elements {
                header += &format!("element {name} {count}\n");
                for (ty, pname) in props {
                    header += &format!("property {ty} {pname}\n");
                }
            }
            header += "end_header\n";
            let mut bytes = header.into_bytes();
            if enc == "ascii" {
                bytes.extend_from_slice(text.as_bytes());
            } else {
                bytes.extend_from_slice(&binary);
            }
            for opts in [WITH_FACES, NO_FACES] {
                let _ = read_sized("fuzz.ply", &bytes, &opts);
                let _ = read_stream("fuzz.ply", &bytes, &opts);
            }
        }
    }

    #[test]
    fn every_truncation_of_a_binary_file_is_an_error() {
        let mut c = PlyCloud::new(vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], ScalarType::F32);
        c.columns.push(Column {
            name: "q".into(),
            data: ColumnData::U16(vec![1, 2]),
        });
        c.faces = Some(vec![[0, 1, 0]]);
        for enc in [Encoding::BinaryLittleEndian, Encoding::BinaryBigEndian] {
            let bytes = write_to_vec(&c, enc);
            for len in 0..bytes.len() {
                assert!(
                    read_sized("t.ply", &bytes[..len], &WITH_FACES).is_err(),
                    "{enc} {len}"
                );
                assert!(
                    read_stream("t.ply", &bytes[..len], &WITH_FACES).is_err(),
                    "{enc} {len}"
                );
            }
            assert!(read_sized("t.ply", &bytes, &WITH_FACES).is_ok());
        }
    }
}
