//! The checks run on every input by the fuzz targets (`fuzz/fuzz_targets/*.rs`) and by the
//! corpus replay test (`tests/it/parsers.rs`, which compiles this file as a module through
//! `#[path]`), so that CI, which has neither nightly Rust nor cargo-fuzz, replays exactly what
//! the fuzzer checks.
//!
//! Each function feeds one input to the library's public entry points and panics (which the
//! fuzzer reports as a crash) when a parser panics, or when a result breaks a rule every
//! result must keep:
//!
//! - an error names the input and says what was wrong (non-empty message, line or field
//!   where the error type carries one);
//! - a successful result is consistent (column lengths, face indices, finite rigid poses,
//!   valid parameters);
//! - the PLY reader gives the same answer whether the input size is known or not, and
//!   whatever the buffer size; a cloud it reads writes and reads back unchanged.
//!
//! Inputs that are not UTF-8 are refused by `load_config` / `read_conf` before parsing (they
//! read the file with `read_to_string`), so the config and `.conf` checks skip them.

use std::io::{BufReader, Cursor};
use std::path::Path;

use beltrami::io::conf::{self, ConfError};
use beltrami::io::config::{self, ConfigError};
use beltrami::io::ply::{self, ColumnData, Encoding, PlyCloud, PlyError, ReadOptions, ScalarType};

/// The name PLY inputs are read under.
pub const PLY_SOURCE: &str = "fuzz-input.ply";
/// The path config inputs are parsed as: its folder does not exist, so every file the
/// config names (a `stanford_conf`, the scans) resolves to a path that does not exist.
pub const CONFIG_PATH: &str = "/nonexistent-beltrami-fuzz/config.yaml";
/// The name `.conf` inputs are parsed under.
pub const CONF_SOURCE: &str = "fuzz-input.conf";

/// What a parser made of an input (for the replay test's counts).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// The parser accepted the input.
    Accepted,
    /// The parser refused the input with an error (that passed the checks).
    Refused,
    /// The input was not handed to the parser (not UTF-8, for text formats).
    Skipped,
}

// ---------------------------------------------------------------------------------------
// PLY
// ---------------------------------------------------------------------------------------

/// Reads `data` as a PLY file with and without faces, as a file of known size
/// ([`ply::read_ply_bytes`]) and as a stream ([`ply::read_ply_from`], with a large and a tiny
/// buffer), and checks the results; an accepted cloud is also written in binary little
/// endian and read back. Returns the outcome of the sized read with faces.
pub fn ply(data: &[u8]) -> Outcome {
    let source = Path::new(PLY_SOURCE);
    let mut outcome = Outcome::Refused;
    for want_faces in [true, false] {
        let opts = ReadOptions { want_faces };
        let sized = ply::read_ply_bytes(data, source, &opts);
        let stream = ply::read_ply_from(Cursor::new(data), source, &opts);
        let tiny = ply::read_ply_from(
            BufReader::with_capacity(7, Cursor::new(data)),
            source,
            &opts,
        );
        for r in [&sized, &stream, &tiny] {
            match r {
                Ok(cloud) => check_cloud(cloud, &opts),
                Err(e) => check_ply_error(e),
            }
        }
        // The buffer size must not change anything, errors included.
        assert_eq!(
            format!("{stream:?}"),
            format!("{tiny:?}"),
            "buffer size changed the result"
        );
        // A known size only adds the up-front count check, which refuses files a stream
        // read could only partly read; it never makes a refused file acceptable.
        if let Ok(cloud) = &sized {
            match &stream {
                Ok(s) => assert_eq!(format!("{cloud:?}"), format!("{s:?}"), "sized vs stream"),
                Err(e) => panic!("the sized read accepted what the stream read refused: {e}"),
            }
            round_trip(cloud, &opts);
            if want_faces {
                outcome = Outcome::Accepted;
            }
        }
    }
    outcome
}

fn check_ply_error(e: &PlyError) {
    let text = e.to_string();
    assert!(
        text.contains(PLY_SOURCE),
        "PLY error does not name the file: {text}"
    );
    match e {
        PlyError::Header { line, message, .. } => {
            assert!(*line >= 1, "header error at line 0: {text}");
            assert!(!message.trim().is_empty(), "empty message: {text}");
        }
        PlyError::Payload {
            element, message, ..
        } => {
            assert!(!element.is_empty(), "payload error without element: {text}");
            assert!(!message.trim().is_empty(), "empty message: {text}");
        }
        PlyError::CountExceedsFile {
            element,
            needed,
            available,
            ..
        } => {
            assert!(!element.is_empty(), "count error without element: {text}");
            assert!(*needed > u128::from(*available), "{text}");
        }
        PlyError::MissingXyz { missing, .. } => assert!(!missing.is_empty(), "{text}"),
        PlyError::PositionType {
            property, found, ..
        } => assert!(!property.is_empty() && !found.is_empty(), "{text}"),
        _ => {}
    }
}

fn check_cloud(cloud: &PlyCloud, opts: &ReadOptions) {
    let n = cloud.positions.len();
    assert!(
        matches!(cloud.position_type, ScalarType::F32 | ScalarType::F64),
        "position type {}",
        cloud.position_type
    );
    for c in &cloud.columns {
        assert_eq!(c.data.len(), n, "column '{}' length", c.name);
        assert!(!c.name.is_empty());
    }
    if let Some(faces) = &cloud.faces {
        assert!(opts.want_faces, "faces read although not asked for");
        for t in faces {
            assert!(
                t.iter().all(|&v| (v as usize) < n),
                "face {t:?} with {n} points"
            );
        }
    }
}

fn same_f64(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

/// Writes `cloud` (binary little endian) and reads it back: the same positions, columns
/// (bit for bit, any NaN matching any NaN) and faces. Clouds the writer refuses (names it
/// cannot write, for example) are skipped.
fn round_trip(cloud: &PlyCloud, opts: &ReadOptions) {
    let mut bytes = Vec::new();
    if ply::write_ply_to(&mut bytes, cloud, Encoding::BinaryLittleEndian).is_err() {
        return;
    }
    let back = match ply::read_ply_bytes(&bytes, Path::new(PLY_SOURCE), opts) {
        Ok(back) => back,
        Err(e) => panic!("a written cloud does not read back: {e}"),
    };
    assert_eq!(back.position_type, cloud.position_type);
    assert_eq!(back.positions.len(), cloud.positions.len());
    for (a, b) in back.positions.iter().zip(&cloud.positions) {
        for k in 0..3 {
            assert!(same_f64(a[k], b[k]), "position {} vs {}", a[k], b[k]);
        }
    }
    assert_eq!(back.columns.len(), cloud.columns.len());
    for (a, b) in back.columns.iter().zip(&cloud.columns) {
        assert_eq!(a.name, b.name);
        let same = match (&a.data, &b.data) {
            (ColumnData::F32(p), ColumnData::F32(q)) => p
                .iter()
                .zip(q)
                .all(|(&u, &v)| same_f64(f64::from(u), f64::from(v))),
            (ColumnData::F64(p), ColumnData::F64(q)) => {
                p.iter().zip(q).all(|(&u, &v)| same_f64(u, v))
            }
            (p, q) => p == q,
        };
        assert!(same, "column '{}' changed in a round trip", a.name);
    }
    // The writer writes faces only when the cloud has them.
    assert_eq!(back.faces, cloud.faces);
}

// ---------------------------------------------------------------------------------------
// YAML config
// ---------------------------------------------------------------------------------------

/// Parses `data` as a config at [`CONFIG_PATH`] and checks the result.
pub fn config(data: &[u8]) -> Outcome {
    let Ok(text) = std::str::from_utf8(data) else {
        return Outcome::Skipped;
    };
    match config::parse_config(text, Path::new(CONFIG_PATH)) {
        Ok(cfg) => {
            assert!(!cfg.jobs.is_empty(), "a config without jobs was accepted");
            for job in &cfg.jobs {
                assert!(!job.name.is_empty());
                assert!(!job.scans.is_empty(), "job '{}' has no scans", job.name);
                assert!(
                    job.targets.windows(2).all(|w| w[0] < w[1]),
                    "targets {:?}",
                    job.targets
                );
                assert!(job.targets.iter().all(|&t| t < job.scans.len()));
                for s in &job.scans {
                    assert!(s.path.is_absolute(), "{}", s.path.display());
                    assert!(s.pose.rotation.iter().all(|v| v.is_finite()));
                    assert!(s.pose.translation.iter().all(|v| v.is_finite()));
                }
                assert!(
                    job.params.problems().is_empty(),
                    "job '{}' accepted with invalid parameters",
                    job.name
                );
            }
            Outcome::Accepted
        }
        Err(e) => {
            check_config_error(&e, text);
            Outcome::Refused
        }
    }
}

/// Number of lines as YAML counts them: LF, CR LF and a lone CR each end a line.
fn yaml_lines(text: &str) -> usize {
    let bytes = text.as_bytes();
    let breaks = bytes
        .iter()
        .enumerate()
        .filter(|&(i, &b)| b == b'\n' || (b == b'\r' && bytes.get(i + 1) != Some(&b'\n')))
        .count();
    breaks + 1
}

fn check_config_error(e: &ConfigError, text: &str) {
    let rendered = e.to_string();
    let problems = e.problems();
    assert!(
        matches!(e, ConfigError::Invalid { .. }),
        "parse_config gave an I/O error: {rendered}"
    );
    assert!(!problems.is_empty(), "an invalid config without problems");
    // YAML counts a lone CR as a line break too (YAML 1.2, 5.4), and an error may point
    // one line past the end (at the end of the input).
    let lines = yaml_lines(text) + 1;
    for p in problems {
        assert!(!p.message.trim().is_empty(), "empty message: {rendered}");
        let line = p
            .line
            .unwrap_or_else(|| panic!("problem without a line: {rendered}"));
        assert!(
            (1..=lines).contains(&line),
            "line {line} of {lines}: {rendered}"
        );
    }
    for line in rendered.lines() {
        assert!(
            line.starts_with(CONFIG_PATH),
            "problem line {line:?} does not name the file: {rendered:?}"
        );
    }
}

// ---------------------------------------------------------------------------------------
// Stanford .conf
// ---------------------------------------------------------------------------------------

/// Parses `data` as a Stanford `.conf` file and checks the result.
pub fn conf(data: &[u8]) -> Outcome {
    let Ok(text) = std::str::from_utf8(data) else {
        return Outcome::Skipped;
    };
    let lines = text.lines().count();
    match conf::parse_conf(text, Path::new(CONF_SOURCE)) {
        Ok(entries) => {
            let mut last = 0;
            for e in &entries {
                assert!(e.line > last && e.line <= lines, "line {}", e.line);
                last = e.line;
                assert!(!e.file.is_empty());
                let r = e.pose.rotation;
                assert!(r.iter().all(|v| v.is_finite()), "rotation {r}");
                assert!(e.pose.translation.iter().all(|v| v.is_finite()));
                let rtr = r.transpose() * r;
                let mut deviation = 0.0_f64;
                for i in 0..3 {
                    for j in 0..3 {
                        let identity = if i == j { 1.0 } else { 0.0 };
                        deviation = deviation.max((rtr[(i, j)] - identity).abs());
                    }
                }
                assert!(deviation < 1e-6, "not orthonormal ({deviation}): {r}");
                assert!(
                    (r.determinant() - 1.0).abs() < 1e-6,
                    "det {}",
                    r.determinant()
                );
            }
            Outcome::Accepted
        }
        Err(e) => {
            let rendered = e.to_string();
            match &e {
                ConfError::Syntax { line, message, .. } => {
                    assert!((1..=lines).contains(line), "line {line} of {lines}");
                    assert!(!message.trim().is_empty(), "empty message: {rendered}");
                    assert!(
                        rendered.starts_with(&format!("{CONF_SOURCE}:{line}: ")),
                        "{rendered}"
                    );
                }
                ConfError::Io { .. } => panic!("parse_conf gave an I/O error: {rendered}"),
            }
            Outcome::Refused
        }
    }
}
