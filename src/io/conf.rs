//! Reader for Stanford 3D Scanning Repository registration files (`.conf`).
//!
//! A `.conf` file lists the range scans of one object and the rigid pose of
//! each, one keyword per line:
//!
//! ```text
//! camera tx ty tz qx qy qz qw          (ignored)
//! bmesh  FILE tx ty tz qx qy qz qw     (one scan)
//! mesh   NAME tx ty tz qx qy qz qw     (a support mesh, skipped)
//! ```
//!
//! `mesh` lines name meshes that are not scans of the object, such as the turntable
//! cylinder of the Stanford dragon's `dragonStandRight.conf` (`mesh dragonStandRight_cybcyl
//! …`), which the repository does not ship; they are checked like `bmesh` lines and
//! returned as [`ConfFile::skipped`] so the caller can say so.
//!
//! Stanford files rotate by the *conjugate* of the stored quaternion, so a
//! `bmesh` line becomes [`Pose::from_stanford`]: `p_world = R(q)ᵀ · p + t`.
//! Blank lines and lines whose first non-blank character is `#` are skipped.
//! `FILE` is kept as written; it is relative to the `.conf` file's folder, and
//! the config loader (`io::config`) resolves it.

use std::path::{Path, PathBuf};

use crate::scanset::Pose;

/// One `bmesh` line of a `.conf` file.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfEntry {
    /// The scan file as written in the `.conf` (relative to the `.conf`'s folder unless absolute).
    pub file: String,
    /// The scan's pose, already converted from the Stanford convention.
    pub pose: Pose,
    /// 1-based line number of the `bmesh` line.
    pub line: usize,
}

/// A `mesh` line: a support mesh that is not a scan, skipped.
#[derive(Debug, Clone, PartialEq)]
pub struct SkippedMesh {
    /// The mesh name as written.
    pub name: String,
    /// 1-based line number of the `mesh` line.
    pub line: usize,
}

/// Everything a `.conf` file says.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ConfFile {
    /// The scans (`bmesh` lines), in file order.
    pub entries: Vec<ConfEntry>,
    /// The support meshes (`mesh` lines), in file order.
    pub skipped: Vec<SkippedMesh>,
}

/// Why a `.conf` file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ConfError {
    /// The file could not be read.
    #[error("cannot read {}: {source}", path.display())]
    Io {
        /// The `.conf` file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A line is not a valid `camera`/`bmesh` line.
    #[error("{}:{line}: {message}", path.display())]
    Syntax {
        /// The `.conf` file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong and what was expected.
        message: String,
    },
}

/// Largest `.conf` file read (bytes): 16 MiB (the Stanford bunny's is under 1 KiB). A larger
/// one is refused after reading one byte more than this.
pub const MAX_CONF_BYTES: u64 = 16 << 20;

/// Reads and parses a `.conf` file (of at most [`MAX_CONF_BYTES`]): its scans only.
pub fn read_conf(path: &Path) -> Result<Vec<ConfEntry>, ConfError> {
    read_conf_file(path).map(|c| c.entries)
}

/// Reads and parses a `.conf` file (of at most [`MAX_CONF_BYTES`]): scans and skipped meshes.
pub fn read_conf_file(path: &Path) -> Result<ConfFile, ConfError> {
    let text = crate::io::read_text_limited(path, MAX_CONF_BYTES, "Stanford .conf file").map_err(
        |source| ConfError::Io {
            path: path.to_path_buf(),
            source,
        },
    )?;
    parse_conf_file(&text, path)
}

/// Parses the text of a `.conf` file into its scans; `path` is only used in error messages.
///
/// Stops at the first bad line.
pub fn parse_conf(text: &str, path: &Path) -> Result<Vec<ConfEntry>, ConfError> {
    parse_conf_file(text, path).map(|c| c.entries)
}

/// Parses the text of a `.conf` file into its scans and skipped support meshes; `path` is
/// only used in error messages.
///
/// Stops at the first bad line.
pub fn parse_conf_file(text: &str, path: &Path) -> Result<ConfFile, ConfError> {
    let mut out = ConfFile::default();
    for (index, raw) in text.lines().enumerate() {
        let line = index + 1;
        let syntax = |message: String| ConfError::Syntax {
            path: path.to_path_buf(),
            line,
            message,
        };
        // Tolerate a byte-order mark on the first line.
        let content = if index == 0 {
            raw.trim_start_matches('\u{feff}')
        } else {
            raw
        };
        let content = content.trim();
        if content.is_empty() || content.starts_with('#') {
            continue;
        }
        let mut fields = content.split_whitespace();
        let keyword = fields.next().unwrap_or_default();
        match keyword {
            "camera" => continue,
            "bmesh" | "mesh" => {}
            other => {
                return Err(syntax(format!(
                    "unknown keyword `{other}`; expected `bmesh FILE tx ty tz qx qy qz qw`, `mesh NAME ...` or `camera ...`"
                )))
            }
        }
        let rest: Vec<&str> = fields.collect();
        if rest.len() != 8 {
            let what = if keyword == "mesh" { "NAME" } else { "FILE" };
            return Err(syntax(format!(
                "expected `{keyword} {what} tx ty tz qx qy qz qw` (a name and 7 numbers), got {} field{} after `{keyword}`",
                rest.len(),
                if rest.len() == 1 { "" } else { "s" }
            )));
        }
        let file = rest[0].to_string();
        let mut numbers = [0.0_f64; 7];
        const NAMES: [&str; 7] = ["tx", "ty", "tz", "qx", "qy", "qz", "qw"];
        for (k, token) in rest[1..].iter().enumerate() {
            numbers[k] = match token.parse::<f64>() {
                Ok(v) if v.is_finite() => v,
                _ => {
                    return Err(syntax(format!(
                        "expected a finite number for {} of `{file}`, got `{token}`",
                        NAMES[k]
                    )))
                }
            };
        }
        let t = [numbers[0], numbers[1], numbers[2]];
        let q = [numbers[3], numbers[4], numbers[5], numbers[6]];
        let pose = Pose::from_stanford(t, q)
            .map_err(|e| syntax(format!("invalid pose for `{file}`: {e}")))?;
        if keyword == "mesh" {
            out.skipped.push(SkippedMesh { name: file, line });
        } else {
            out.entries.push(ConfEntry { file, pose, line });
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Vector3};

    const BUN_CONF: &str = include_str!("../../data/bunny/bun.conf");

    #[test]
    fn bunny_conf_has_ten_rigid_scans() {
        let entries = parse_conf(BUN_CONF, Path::new("data/bunny/bun.conf")).unwrap();
        assert_eq!(entries.len(), 10);
        let files: Vec<&str> = entries.iter().map(|e| e.file.as_str()).collect();
        assert_eq!(
            files,
            [
                "bun000.ply",
                "bun045.ply",
                "bun090.ply",
                "bun180.ply",
                "bun270.ply",
                "top2.ply",
                "top3.ply",
                "bun315.ply",
                "chin.ply",
                "ear_back.ply"
            ]
        );
        for (k, e) in entries.iter().enumerate() {
            // Line 1 is the camera line.
            assert_eq!(e.line, k + 2);
            let r = e.pose.rotation;
            assert!((r.transpose() * r - Matrix3::identity()).abs().max() < 1e-9);
            assert!((r.determinant() - 1.0).abs() < 1e-9);
        }
        assert_eq!(entries[0].pose, Pose::identity());
        // bun045: translation as written, rotation is the conjugate of the stored quaternion.
        let e = &entries[1];
        assert_eq!(
            e.pose.translation,
            Vector3::new(-0.0520211, -0.000383981, -0.0109223)
        );
        let standard = Pose::from_translation_quaternion(
            [-0.0520211, -0.000383981, -0.0109223],
            [0.00548449, -0.294635, -0.0038555, 0.955586],
        )
        .unwrap();
        assert!(
            (e.pose.rotation - standard.rotation.transpose())
                .abs()
                .max()
                < 1e-12
        );
    }

    #[test]
    fn comments_blank_lines_and_camera_are_skipped() {
        let text = "# header\n\n   \ncamera 0 0 0 0 0 0 1\r\n  bmesh a.ply 1 2 3 0 0 0 1\r\n";
        let entries = parse_conf(text, Path::new("x.conf")).unwrap();
        assert_eq!(entries.len(), 1);
        assert_eq!(entries[0].file, "a.ply");
        assert_eq!(entries[0].line, 5);
        assert_eq!(entries[0].pose.translation, Vector3::new(1.0, 2.0, 3.0));
    }

    fn syntax_error(text: &str) -> (usize, String) {
        match parse_conf(text, Path::new("dir/x.conf")) {
            Err(ConfError::Syntax {
                line,
                message,
                path,
            }) => {
                assert_eq!(path, Path::new("dir/x.conf"));
                (line, message)
            }
            other => panic!("expected a syntax error, got {other:?}"),
        }
    }

    #[test]
    fn bad_lines_report_their_line_number() {
        let ok = "bmesh a.ply 0 0 0 0 0 0 1\n";
        let (line, msg) = syntax_error(&format!("{ok}bmesh b.ply 0 0 0 0 0 1\n"));
        assert_eq!(line, 2);
        assert!(
            msg.contains("7 numbers") && msg.contains("got 7 fields"),
            "{msg}"
        );

        let (line, msg) = syntax_error(&format!("{ok}\n# c\nbmesh b.ply 0 0 x 0 0 0 1\n"));
        assert_eq!(line, 4);
        assert!(
            msg.contains("finite number for tz") && msg.contains("`x`"),
            "{msg}"
        );

        let (line, msg) = syntax_error("bmesh b.ply 0 0 0 0 0 0 inf\n");
        assert_eq!(line, 1);
        assert!(msg.contains("qw"), "{msg}");

        let (line, msg) = syntax_error(&format!("{ok}meshes b.ply 0 0 0 0 0 0 1\n"));
        assert_eq!(line, 2);
        assert!(msg.contains("unknown keyword `meshes`"), "{msg}");

        let (line, msg) = syntax_error(&format!("{ok}mesh cyl 0 0 0 0 0 1\n"));
        assert_eq!(line, 2);
        assert!(
            msg.contains("`mesh NAME") && msg.contains("got 7 fields"),
            "{msg}"
        );

        let (line, msg) = syntax_error("bmesh b.ply 0 0 0 0 0 0 0\n");
        assert_eq!(line, 1);
        assert!(
            msg.contains("invalid pose") && msg.contains("zero length"),
            "{msg}"
        );

        let (line, msg) = syntax_error("bmesh\n");
        assert_eq!(line, 1);
        assert!(msg.contains("got 0 fields"), "{msg}");

        let err = parse_conf("bmesh b.ply 1\n", Path::new("dir/x.conf")).unwrap_err();
        assert!(
            err.to_string().starts_with("dir/x.conf:1: expected"),
            "{err}"
        );
    }

    /// The Stanford dragon's turntable sets: `camera`, then a `mesh` line naming the support
    /// cylinder (not shipped), then `bmesh` lines, some with negative w.
    #[test]
    fn camera_mesh_and_negative_w_quaternions_load() {
        let text = "camera -0.0172 -0.0936 -0.734 -0.0461723 0.970603 -0.235889 0.0124573\n\
                    mesh dragonStandRight_cybcyl -0.00198 -0.0625 -0.0162 0.000176 0.0244 0.00247 0.9997\n\
                    bmesh dragonStandRight_0.ply -0.00198 -0.0625 -0.0162 0.000176 0.0244 0.00247 0.9997\n\
                    bmesh dragonStandRight_24.ply -0.0022 -0.0623 -0.0156 -0.00243 0.0244 0.203 -0.979\n";
        let conf = parse_conf_file(text, Path::new("dragon.conf")).unwrap();
        assert_eq!(
            conf.skipped,
            vec![SkippedMesh {
                name: "dragonStandRight_cybcyl".into(),
                line: 2
            }]
        );
        assert_eq!(conf.entries.len(), 2);
        assert_eq!(conf.entries[1].line, 4);
        // q and −q are the same rotation: a negative w changes nothing but the sign.
        let neg = &conf.entries[1].pose;
        let pos = Pose::from_stanford(
            [-0.0022, -0.0623, -0.0156],
            [0.00243, -0.0244, -0.203, 0.979],
        )
        .unwrap();
        assert!((neg.rotation - pos.rotation).abs().max() < 1e-12);
        let r = neg.rotation;
        assert!((r.transpose() * r - Matrix3::identity()).abs().max() < 1e-9);
        assert_eq!(parse_conf(text, Path::new("d.conf")).unwrap(), conf.entries);
    }

    #[test]
    fn missing_file_is_an_io_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("none.conf");
        assert!(matches!(read_conf(&path), Err(ConfError::Io { .. })));
        std::fs::write(&path, "bmesh a.ply 0 0 0 0 0 0 1\n").unwrap();
        assert_eq!(read_conf(&path).unwrap().len(), 1);
    }
}
