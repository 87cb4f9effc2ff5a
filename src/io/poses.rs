//! A job's scans and poses written as a config that `beltrami run` loads (`output.poses`).
//!
//! The job (`crate::job`) decides the poses (the registration's rigid correction composed
//! with each input pose, or the input poses) and the comments; this module writes them as
//! schema-version-1 YAML: each scan's name, path (relative to the written file's folder),
//! weight and noise level as the job had them, and its pose as a row-major `matrix` in the
//! config's convention (`p_world = R · p + t`, docs/config.md "Poses"), whatever form the
//! input pose had (a Stanford `.conf` pose included, so no conjugate quaternion appears).
//! Numbers are written with Rust's shortest round-trip formatting (`{:?}`), so loading the
//! file gives back the very same `f64` values.

use std::fmt::Write as _;
use std::path::{Component, Path, PathBuf};

use crate::io::atomic::{self, Staged};
use crate::scanset::Pose;

/// Why the poses config could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PosesError {
    /// A scan path cannot be written into a YAML (UTF-8) file.
    #[error("{}: cannot write the poses config: scan path {} is not UTF-8", path.display(), scan.display())]
    NotUtf8 {
        /// The poses config.
        path: PathBuf,
        /// The scan path.
        scan: PathBuf,
    },
    /// Its folder cannot be created.
    #[error("{}: cannot create output folder: {source}", path.display())]
    Dir {
        /// The folder.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The temporary file could not be written.
    #[error("{}: cannot write the poses config: {source}", path.display())]
    Write {
        /// The poses config.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// One scan of the written config.
#[derive(Debug, Clone)]
pub struct PosesScan<'a> {
    /// The scan's name.
    pub name: &'a str,
    /// Its file (absolute, as the job read it).
    pub path: &'a Path,
    /// The pose to write.
    pub pose: Pose,
    /// Channel weight, if the job's config gave one.
    pub weight: Option<f64>,
    /// The scan's noise level, if the job's config gave one.
    pub noise_sigma: Option<f64>,
    /// Comment lines written above the scan (without `#`).
    pub comments: Vec<String>,
}

/// The written config: one job.
#[derive(Debug, Clone)]
pub struct PosesConfig<'a> {
    /// The job's name.
    pub job: &'a str,
    /// Comment lines at the top of the file (without `#`).
    pub header: Vec<String>,
    /// The scans, in the job's order.
    pub scans: Vec<PosesScan<'a>>,
    /// The scans to denoise by name; `None`: all.
    pub denoise: Option<Vec<&'a str>>,
    /// Whether the written job has a merged output (else per-scan outputs only).
    pub merged: bool,
    /// Whether the written job has per-scan outputs.
    pub per_scan: bool,
    /// `output.ascii`.
    pub ascii: bool,
}

/// The folder, beside the written config, that its job's outputs go to: `<file stem>-out`,
/// so that running it does not replace the outputs of the job that wrote it.
pub fn output_folder(dest: &Path) -> String {
    let stem = dest
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "poses".into());
    format!("{stem}-out")
}

/// The YAML text of `cfg`, to be written at `dest` (scan paths relative to its folder).
pub fn poses_yaml(cfg: &PosesConfig<'_>, dest: &Path) -> Result<String, PosesError> {
    let dir = dest.parent().unwrap_or(Path::new(""));
    let mut y = String::new();
    for line in &cfg.header {
        comment(&mut y, "", line);
    }
    y.push_str("version: 1\njobs:\n");
    let _ = writeln!(y, "  - name: {}", quote(cfg.job));
    y.push_str("    scans:\n");
    for s in &cfg.scans {
        for line in &s.comments {
            comment(&mut y, "      ", line);
        }
        let rel = relative_path(dir, s.path);
        let Some(text) = rel.to_str() else {
            return Err(PosesError::NotUtf8 {
                path: dest.to_path_buf(),
                scan: s.path.to_path_buf(),
            });
        };
        let _ = writeln!(y, "      - name: {}", quote(s.name));
        let _ = writeln!(y, "        path: {}", quote(text));
        let m = s.pose.to_row_major();
        let rows: Vec<String> = m[..12]
            .chunks(4)
            .map(|r| {
                r.iter()
                    .map(|v| format!("{v:?}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            })
            .collect();
        let _ = writeln!(
            y,
            "        matrix: [{},\n                 0, 0, 0, 1]",
            rows.join(",\n                 ")
        );
        if let Some(w) = s.weight {
            let _ = writeln!(y, "        weight: {w:?}");
        }
        if let Some(n) = s.noise_sigma {
            let _ = writeln!(y, "        noise_sigma: {n:?}");
        }
    }
    match &cfg.denoise {
        None => y.push_str("    denoise: all\n"),
        Some(names) => {
            let list: Vec<String> = names.iter().map(|n| quote(n)).collect();
            let _ = writeln!(y, "    denoise: [{}]", list.join(", "));
        }
    }
    let out = output_folder(dest);
    y.push_str("    output:\n");
    if cfg.merged || !cfg.per_scan {
        let _ = writeln!(y, "      merged: {}", quote(&format!("{out}/denoised.ply")));
    }
    if cfg.per_scan {
        let _ = writeln!(y, "      per_scan_dir: {}", quote(&format!("{out}/scans")));
    }
    if cfg.ascii {
        y.push_str("      ascii: true\n");
    }
    Ok(y)
}

/// Creates `dest`'s folder and writes `cfg` to a fsynced temporary beside it; the caller
/// renames it into place with [`Staged::commit`] (with the job's other outputs).
pub fn stage_poses(dest: &Path, cfg: &PosesConfig<'_>) -> Result<Staged, PosesError> {
    stage_poses_at(dest, dest, cfg)
}

/// Like [`stage_poses`], but the file (with its paths relative to `dest`'s folder) is
/// staged at `write_to` instead: a sharded run's part file of the output `dest`.
pub fn stage_poses_at(
    dest: &Path,
    write_to: &Path,
    cfg: &PosesConfig<'_>,
) -> Result<Staged, PosesError> {
    for dir in [dest, write_to]
        .iter()
        .filter_map(|p| p.parent())
        .filter(|d| !d.as_os_str().is_empty())
    {
        std::fs::create_dir_all(dir).map_err(|source| PosesError::Dir {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    // After the folder exists, so the relative paths can follow its real location.
    let text = poses_yaml(cfg, dest)?;
    atomic::stage(write_to, |w| std::io::Write::write_all(w, text.as_bytes())).map_err(|source| {
        PosesError::Write {
            path: write_to.to_path_buf(),
            source,
        }
    })
}

/// One `# ` comment line (control characters replaced, so it stays one line).
fn comment(y: &mut String, indent: &str, text: &str) {
    let clean: String = text
        .chars()
        .map(|c| if c.is_control() { '?' } else { c })
        .collect();
    if clean.is_empty() {
        let _ = writeln!(y, "{indent}#");
    } else {
        let _ = writeln!(y, "{indent}# {clean}");
    }
}

/// A YAML double-quoted scalar: always a string, whatever it looks like (`"001"`, `true`).
pub fn quote(s: &str) -> String {
    let mut q = String::with_capacity(s.len() + 2);
    q.push('"');
    for c in s.chars() {
        match c {
            '"' => q.push_str("\\\""),
            '\\' => q.push_str("\\\\"),
            c if c.is_control() || matches!(c, '\u{2028}' | '\u{2029}' | '\u{feff}') => {
                let _ = write!(q, "\\u{:04x}", c as u32);
            }
            c => q.push(c),
        }
    }
    q.push('"');
    q
}

/// `file` relative to the folder `dir`: both made absolute and resolved (symbolic links of
/// the folders followed where they exist, so that `..` in the result climbs the real
/// folders), then the common leading part replaced by `..` steps. The absolute path when
/// they share no root (another drive).
pub fn relative_path(dir: &Path, file: &Path) -> PathBuf {
    let dir = resolved(dir);
    let file = match (file.parent(), file.file_name()) {
        (Some(parent), Some(name)) => resolved(parent).join(name),
        _ => resolved(file),
    };
    let a: Vec<Component> = dir.components().collect();
    let b: Vec<Component> = file.components().collect();
    let common = a.iter().zip(&b).take_while(|(x, y)| x == y).count();
    if common == 0 {
        return file;
    }
    let mut out = PathBuf::new();
    for _ in common..a.len() {
        out.push("..");
    }
    for c in &b[common..] {
        out.push(c.as_os_str());
    }
    out
}

/// Absolute, with symbolic links resolved where the path exists, else lexically normalised.
fn resolved(p: &Path) -> PathBuf {
    p.canonicalize()
        .unwrap_or_else(|_| crate::job::normalise(p))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::config::parse_config;
    use nalgebra::{Rotation3, Vector3};

    #[test]
    fn relative_paths_climb_to_the_common_folder() {
        assert_eq!(
            relative_path(
                Path::new("/nowhere/a/out"),
                Path::new("/nowhere/a/scans/s.ply")
            ),
            PathBuf::from("../scans/s.ply")
        );
        assert_eq!(
            relative_path(Path::new("/nowhere/a"), Path::new("/nowhere/a/s.ply")),
            PathBuf::from("s.ply")
        );
        assert_eq!(
            relative_path(
                Path::new("/nowhere/a/./b/.."),
                Path::new("/nowhere/x/s.ply")
            ),
            PathBuf::from("../x/s.ply")
        );
    }

    #[test]
    fn quoted_strings_stay_strings() {
        assert_eq!(quote("001"), "\"001\"");
        assert_eq!(quote("a\"b\\c"), "\"a\\\"b\\\\c\"");
        assert_eq!(quote("x\ny"), "\"x\\u000ay\"");
    }

    /// The text loads as a config with the same names, paths, weights and poses, bit for bit.
    #[test]
    fn written_config_loads_with_the_same_values() {
        let rot = *Rotation3::from_scaled_axis(Vector3::new(0.3, -1.1, 0.7)).matrix();
        let poses = [
            Pose {
                rotation: rot,
                translation: Vector3::new(1.0 / 3.0, -2e-7, 123456.789),
            },
            Pose::identity(),
        ];
        let dir = Path::new("/nowhere/set");
        let paths = [dir.join("scans/a b.ply"), dir.join("other/\"q\" #1.ply")];
        let cfg = PosesConfig {
            job: "j",
            header: vec!["made by a test".into(), String::new(), "line\nbreak".into()],
            scans: vec![
                PosesScan {
                    name: "001",
                    path: &paths[0],
                    pose: poses[0],
                    weight: Some(0.1),
                    noise_sigma: Some(1e-5),
                    comments: vec!["first".into()],
                },
                PosesScan {
                    name: "yes",
                    path: &paths[1],
                    pose: poses[1],
                    weight: None,
                    noise_sigma: None,
                    comments: Vec::new(),
                },
            ],
            denoise: Some(vec!["yes"]),
            merged: false,
            per_scan: true,
            ascii: true,
        };
        let dest = dir.join("out/poses.yaml");
        let text = poses_yaml(&cfg, &dest).unwrap();
        assert!(
            text.starts_with("# made by a test\n#\n# line?break\nversion: 1\n"),
            "{text}"
        );
        let loaded = parse_config(&text, &dest).unwrap_or_else(|e| panic!("{e}\n{text}"));
        let job = &loaded.jobs[0];
        assert_eq!(job.name, "j");
        assert_eq!(job.scans.len(), 2);
        for (k, s) in job.scans.iter().enumerate() {
            assert_eq!(s.name, cfg.scans[k].name);
            assert_eq!(
                s.path,
                dest.parent()
                    .unwrap()
                    .join(relative_path(dest.parent().unwrap(), &paths[k]))
            );
            assert_eq!(s.pose, poses[k], "scan {k}");
            assert_eq!(s.weight, cfg.scans[k].weight);
            assert_eq!(s.noise_sigma, cfg.scans[k].noise_sigma);
        }
        assert_eq!(job.targets, vec![1]);
        assert_eq!(job.output.merged, None);
        assert_eq!(
            job.output.per_scan_dir.as_deref(),
            Some(dir.join("out/poses-out/scans").as_path())
        );
        assert!(job.output.ascii);
    }
}
