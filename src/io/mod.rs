//! File formats: PLY clouds, YAML configs, Stanford `.conf` registrations, and a job's
//! poses written back as a config.
pub mod atomic;
pub mod conf;
pub mod config;
pub mod e57;
pub mod las;
pub mod ply;
pub mod poses;

use std::io::{self, Read};
use std::path::Path;

/// Reads the UTF-8 text file at `path`, of at most `limit` bytes.
///
/// A larger file is refused after reading `limit + 1` bytes, so that naming a huge file by
/// mistake (a scan instead of a config) or an endless one (`/dev/zero`) fails quickly
/// instead of filling memory. Errors are `InvalidData` for a file that is too large or not
/// UTF-8, and those of opening and reading the file otherwise.
pub(crate) fn read_text_limited(path: &Path, limit: u64, what: &str) -> io::Result<String> {
    let file = std::fs::File::open(path)?;
    let mut bytes = Vec::new();
    file.take(limit.saturating_add(1)).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > limit {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("the file is larger than {limit} bytes, the most a {what} may have"),
        ));
    }
    String::from_utf8(bytes).map_err(|e| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!(
                "the file is not UTF-8 text (invalid byte at offset {})",
                e.utf8_error().valid_up_to()
            ),
        )
    })
}

/// What a scan read from an E57 or LAS/LAZ file keeps so that it can be written back in
/// its own format ([`e57::stage_e57`], [`las::stage_las`]).
#[derive(Debug, Clone, Default)]
pub enum ScanData {
    /// A PLY file: nothing beyond its cloud.
    #[default]
    Ply,
    /// One Data3D of an E57 file.
    E57(Box<e57::E57Scan>),
    /// Points of a LAS/LAZ file.
    Las(Box<las::LasScan>),
}
