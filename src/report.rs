//! The run report: what each job of a run read, derived, did and wrote,
//! serialised as JSON (`--report FILE.json`) and summarised for people; [`html`]
//! writes the visual report (`--html FILE`) with the renders of [`render`].

pub mod html;
pub mod render;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::flow::registration::RegistrationReport;
use crate::job::{InterScanChange, JobReport};
use crate::params::RegistrationMode;

/// Outcome of one job.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JobStatus {
    /// All outputs written.
    Succeeded,
    /// The job failed; nothing it would have written is left half-done.
    Failed,
    /// Not run: `--skip-existing` found it finished by an earlier run (same fingerprint,
    /// every output present with the recorded size).
    Skipped,
    /// Stopped by an interruption before its computation; nothing written.
    Interrupted,
    /// Not started because the run was interrupted (or, in a report written during the
    /// run, not started yet).
    NotRun,
    /// Running (only in a report written during the run; a report left with it came
    /// from a run that was killed).
    Running,
}

impl JobStatus {
    /// Whether the job's outputs are complete and current (succeeded now or earlier).
    pub fn is_done(self) -> bool {
        matches!(self, JobStatus::Succeeded | JobStatus::Skipped)
    }

    /// The status as written in the JSON report.
    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Succeeded => "succeeded",
            JobStatus::Failed => "failed",
            JobStatus::Skipped => "skipped",
            JobStatus::Interrupted => "interrupted",
            JobStatus::NotRun => "not_run",
            JobStatus::Running => "running",
        }
    }
}

/// One output file of a finished job.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct OutputFile {
    /// The file.
    pub path: PathBuf,
    /// Its size in bytes when it was written.
    pub bytes: u64,
}

impl OutputFile {
    /// Records `path` with its current size.
    pub fn of(path: &Path) -> std::io::Result<OutputFile> {
        Ok(OutputFile {
            path: path.to_path_buf(),
            bytes: std::fs::metadata(path)?.len(),
        })
    }
}

/// One job's entry in the run report.
#[derive(Debug, Clone, Serialize)]
pub struct JobEntry {
    /// Job name.
    pub name: String,
    /// Outcome.
    pub status: JobStatus,
    /// The error, with its causes, when it failed.
    pub error: Option<String>,
    /// Details, when it succeeded.
    pub report: Option<JobReport>,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// The job's fingerprint (`job::fingerprint`), for `--skip-existing`.
    pub fingerprint: Option<String>,
    /// The files it wrote (succeeded) or that an earlier run wrote (skipped).
    pub outputs: Vec<OutputFile>,
    /// For a skipped job: its entry in the earlier report, verbatim.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub previous: Option<serde_json::Value>,
}

impl JobEntry {
    /// An entry with only a name and a status.
    pub fn new(name: &str, status: JobStatus) -> JobEntry {
        JobEntry {
            name: name.to_string(),
            status,
            error: None,
            report: None,
            seconds: 0.0,
            fingerprint: None,
            outputs: Vec::new(),
            previous: None,
        }
    }
}

/// The whole run.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// `beltrami` version.
    pub version: String,
    /// The config file, when there was one.
    pub config: Option<PathBuf>,
    /// Worker threads used.
    pub threads: usize,
    /// Whether an interruption (SIGINT, SIGTERM, SIGHUP) stopped the run.
    pub interrupted: bool,
    /// Whether the run has ended (false in the report written after each job).
    pub finished: bool,
    /// Jobs in run order.
    pub jobs: Vec<JobEntry>,
    /// Peak resident memory of the process so far, bytes, as the OS reports it
    /// (Linux `VmHWM`; absent elsewhere).
    pub peak_rss_bytes: Option<u64>,
}

impl RunReport {
    /// Whether every job succeeded.
    pub fn all_succeeded(&self) -> bool {
        self.jobs.iter().all(|j| j.status.is_done())
    }

    /// The process exit code: 0 when every job succeeded (or was skipped as finished),
    /// 130 when the run was interrupted, else 1.
    pub fn exit_code(&self) -> i32 {
        if self.interrupted {
            EXIT_INTERRUPTED
        } else if self.all_succeeded() {
            0
        } else {
            1
        }
    }

    /// A short human summary, one block per job.
    pub fn summary(&self) -> String {
        let mut s = String::new();
        for j in &self.jobs {
            match (&j.status, &j.report) {
                (JobStatus::Succeeded, Some(r)) => {
                    let d = &r.denoise;
                    let _ = writeln!(
                        s,
                        "job '{}': ok in {:.1} s: {} scans, {} target points, σ = {:.4e}{}, R = {:.4e}, k = {:?}",
                        j.name,
                        j.seconds,
                        r.scans.len(),
                        r.target_points,
                        d.sigma,
                        if d.sigma_estimated { " (estimated)" } else { "" },
                        d.scales.radius,
                        d.scales.k_per_scan,
                    );
                    if let (Some(first), Some(last)) = (d.iterations.first(), d.iterations.last()) {
                        let _ = writeln!(
                            s,
                            "  {} iterations{}: mean |δ| {:.3e} → {:.3e}; held back (no coverage) {} of {}; mean channels per point {:.2}",
                            d.iterations.len(),
                            if d.stopped_early { " (stopped by tol)" } else { "" },
                            first.mean_abs_delta,
                            last.mean_abs_delta,
                            last.held_no_coverage,
                            r.target_points,
                            last.mean_channels,
                        );
                        let (scan, point) = (last.scan_triangulated, last.point_triangulated);
                        if scan > 0 {
                            let _ = writeln!(
                                s,
                                "  resampling (last iteration): {:.1} % of {} channels from their scan's own triangles, the rest on triangles of the point's neighbours",
                                100.0 * scan as f64 / (scan + point) as f64,
                                scan + point,
                            );
                        }
                        if last.degenerate_normal > 0 || last.non_finite > 0 {
                            let _ = writeln!(
                                s,
                                "  held in place: {} points without a defined normal (collinear, coincident or isolated neighbours), {} with a non-finite update",
                                last.degenerate_normal, last.non_finite
                            );
                        }
                    }
                    if let Some(line) = registration_line(d.registration.as_ref()) {
                        let _ = writeln!(s, "  {line}");
                    }
                    if d.unstructured {
                        let _ = writeln!(
                            s,
                            "  unstructured cloud (one scan, no plausible sensor position): {}moves along the normals",
                            match (d.sigma_estimated, d.sigma_calibration) {
                                (true, _) if d.sigma_slab.is_some_and(|m| m.applies()) => {
                                    let m = d.sigma_slab.expect("checked");
                                    format!(
                                        "σ from 3D neighbourhoods (thin slabs: two sheets {:.2} σ apart, kurtosis {:.2}), ",
                                        2.0 * m.half_gap / m.sigma,
                                        m.kurtosis
                                    )
                                }
                                (true, Some(f)) if f < 1.0 => format!(
                                    "σ from 3D neighbourhoods (× {:.3} for the estimator's bias, measured by simulation), ",
                                    1.0 / f
                                ),
                                (true, _) => "σ from 3D neighbourhoods, ".to_string(),
                                _ => String::new(),
                            }
                        );
                    }
                    if d.thin_parts {
                        let _ = writeln!(
                            s,
                            "  thin parts: the far side left out at {} points (last iteration)",
                            d.iterations.last().map_or(0, |l| l.thin_part)
                        );
                    }
                    if let Some(last) = d.iterations.last().filter(|l| l.smaller_radius > 0) {
                        let _ = writeln!(
                            s,
                            "  adaptive radius: {} points fitted within less than R (last iteration)",
                            last.smaller_radius
                        );
                    }
                    if d.slab_points > 0 {
                        let _ = writeln!(
                            s,
                            "  slabs too thin to split: {} points moved onto the face on their side and held",
                            d.slab_points
                        );
                    }
                    if d.noiseless {
                        let _ = writeln!(
                            s,
                            "  noiseless: σ auto measured {:.3e}, below a millionth of the job's extent; points passed through unchanged (normals estimated)",
                            d.sigma
                        );
                    }
                    if d.fusion_scale > 0.0 && d.sigma > 0.0 {
                        let _ = writeln!(
                            s,
                            "  fusion: robust on {:.4e} = max(σ, disagreement {:.4e}, {:.1} σ)",
                            d.fusion_scale,
                            d.disagreement,
                            d.disagreement / d.sigma
                        );
                    }
                    let _ = writeln!(s, "  {}", inter_scan_line(&r.inter_scan, r.inter_scan_s));
                    for o in &r.outputs {
                        let _ = writeln!(s, "  wrote {}", o.display());
                    }
                    for note in group_notes(&r.notes) {
                        let _ = writeln!(s, "  note: {note}");
                    }
                }
                (JobStatus::Succeeded, None) => {
                    // A sharded run's tiles of a tiled job: partial results, no outputs yet.
                    let _ = writeln!(
                        s,
                        "job '{}': {} tile results written (partial: `beltrami merge` writes the outputs)",
                        j.name,
                        j.outputs.len()
                    );
                }
                (JobStatus::Skipped, _) => {
                    let _ = writeln!(s, "job '{}': skipped: finished in an earlier run", j.name);
                }
                (JobStatus::Interrupted, _) => {
                    let _ = writeln!(
                        s,
                        "job '{}': INTERRUPTED before denoising; nothing written",
                        j.name
                    );
                }
                (JobStatus::NotRun, _) => {
                    let _ = writeln!(s, "job '{}': not run", j.name);
                }
                (JobStatus::Running, _) => {
                    let _ = writeln!(s, "job '{}': running", j.name);
                }
                _ => {
                    let _ = writeln!(
                        s,
                        "job '{}': FAILED: {}",
                        j.name,
                        j.error.as_deref().unwrap_or("unknown error")
                    );
                }
            }
        }
        let count = |st: JobStatus| self.jobs.iter().filter(|j| j.status == st).count();
        let _ = write!(
            s,
            "{} of {} jobs succeeded",
            count(JobStatus::Succeeded),
            self.jobs.len()
        );
        for (st, what) in [
            (JobStatus::Skipped, "skipped (finished earlier)"),
            (JobStatus::Failed, "failed"),
            (JobStatus::Interrupted, "interrupted"),
            (JobStatus::NotRun, "not run"),
        ] {
            let n = count(st);
            if n > 0 {
                let _ = write!(s, ", {n} {what}");
            }
        }
        if self.interrupted {
            let _ = write!(s, " (interrupted; rerun with --skip-existing to finish)");
        }
        let _ = writeln!(s);
        s
    }
}

/// What `registration` did, in one line (none without a registration).
fn registration_line(r: Option<&RegistrationReport>) -> Option<String> {
    let r = r?;
    let (Some(before), Some(after)) = (r.residual_before, r.residual_after) else {
        return Some("registration: no scan pair overlaps; poses kept".to_string());
    };
    let mode = |m: RegistrationMode| match m {
        RegistrationMode::Rigid => "rigid",
        RegistrationMode::Warp => "warp",
        RegistrationMode::RigidWarp => "rigid_warp",
        RegistrationMode::Auto => "auto",
        RegistrationMode::Off => "off",
    };
    let tried = if r.tried.is_empty() {
        String::new()
    } else {
        let parts: Vec<String> = r
            .tried
            .iter()
            .map(|c| {
                format!(
                    "{} → {}",
                    mode(c.mode),
                    c.residual_after.map_or("—".into(), |v| format!("{v:.4e}"))
                )
            })
            .collect();
        format!(" (tried {})", parts.join(", "))
    };
    let moved = r.scans.iter().map(|c| c.rms_move).fold(0.0, f64::max);
    Some(if r.applied {
        format!(
            "registration: {} applied, overlap distance {before:.4e} → {after:.4e} ({:.3}), largest RMS move of a scan {moved:.4e}{tried}",
            mode(r.mode),
            after / before
        )
    } else {
        format!(
            "registration: poses kept — the best model lowers the overlap distance only {before:.4e} → {after:.4e} ({:.3} > {}){tried}",
            after / before,
            r.options.accept_ratio
        )
    })
}

/// `inter-scan residual X → Y (ratio)`, world units (docs/metrics.md).
fn inter_scan_line(c: &InterScanChange, seconds: f64) -> String {
    let (before, after) = (&c.before, &c.after);
    match (before.overall, after.overall) {
        (Some(x), Some(y)) => {
            let mut line = format!(
                "inter-scan residual {x:.4e} → {y:.4e} ({:.3}): median distance to the other scans' local planes, over {}{} of {} scan pairs",
                y / x,
                before.pairs_counted,
                if after.pairs_counted == before.pairs_counted {
                    String::new()
                } else {
                    format!(" → {}", after.pairs_counted)
                },
                after.pairs.len()
            );
            let same =
                c.common_pairs == before.pairs_counted && c.common_pairs == after.pairs_counted;
            if let (false, Some(x), Some(y)) = (same, c.common_before, c.common_after) {
                let _ = write!(
                    line,
                    "; {x:.4e} → {y:.4e} ({:.3}) over the {} counted in both",
                    y / x,
                    c.common_pairs
                );
            }
            let _ = write!(line, " ({seconds:.2} s)");
            line
        }
        _ => format!(
            "inter-scan residual: not measured ({} of {} scan pairs overlap enough)",
            before.pairs_counted.min(after.pairs_counted),
            after.pairs.len()
        ),
    }
}

/// Exit code of an interrupted run (128 + SIGINT, whichever signal it was).
pub const EXIT_INTERRUPTED: i32 = 130;

/// What an earlier report says about one job.
#[derive(Debug, Clone, PartialEq)]
pub struct PreviousJob {
    /// Its status there.
    pub status: String,
    /// Its fingerprint there.
    pub fingerprint: Option<String>,
    /// The outputs recorded there.
    pub outputs: Vec<OutputFile>,
    /// The entry verbatim.
    pub entry: serde_json::Value,
}

/// Why an earlier report cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("{}: cannot read the earlier report for --skip-existing: {message}", path.display())]
pub struct PreviousReportError {
    /// The report.
    pub path: PathBuf,
    /// What is wrong.
    pub message: String,
}

/// The jobs of an earlier run report (`--report` file), by name. A missing file gives
/// an empty list (nothing finished yet); an unreadable or malformed one is an error.
pub fn read_previous(path: &Path) -> Result<Vec<(String, PreviousJob)>, PreviousReportError> {
    let err = |message: String| PreviousReportError {
        path: path.to_path_buf(),
        message,
    };
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(err(e.to_string())),
    };
    let json: serde_json::Value =
        serde_json::from_slice(&bytes).map_err(|e| err(format!("not JSON: {e}")))?;
    let jobs = json
        .get("jobs")
        .and_then(|j| j.as_array())
        .ok_or_else(|| err("no `jobs` list (not a beltrami run report?)".into()))?;
    let mut out = Vec::new();
    for j in jobs {
        let Some(name) = j.get("name").and_then(|n| n.as_str()) else {
            return Err(err("a job entry without a name".into()));
        };
        let outputs = j
            .get("outputs")
            .and_then(|o| o.as_array())
            .map(|list| {
                list.iter()
                    .filter_map(|o| {
                        Some(OutputFile {
                            path: PathBuf::from(o.get("path")?.as_str()?),
                            bytes: o.get("bytes")?.as_u64()?,
                        })
                    })
                    .collect()
            })
            .unwrap_or_default();
        out.push((
            name.to_string(),
            PreviousJob {
                status: j
                    .get("status")
                    .and_then(|s| s.as_str())
                    .unwrap_or("")
                    .to_string(),
                fingerprint: j
                    .get("fingerprint")
                    .and_then(|f| f.as_str())
                    .map(str::to_string),
                outputs,
                entry: j.clone(),
            },
        ));
    }
    Ok(out)
}

impl PreviousJob {
    /// Whether this earlier entry shows the job finished with the same `fingerprint`
    /// and exactly the `outputs` it would write now, each still present with its
    /// recorded size; `Err` says why not.
    pub fn finished(&self, fingerprint: &str, outputs: &[PathBuf]) -> Result<(), String> {
        if self.status != JobStatus::Succeeded.as_str()
            && self.status != JobStatus::Skipped.as_str()
        {
            return Err(format!("its earlier status is '{}'", self.status));
        }
        if self.fingerprint.as_deref() != Some(fingerprint) {
            return Err("its config, parameters or input files changed".into());
        }
        let mut recorded: Vec<&Path> = self.outputs.iter().map(|o| o.path.as_path()).collect();
        let mut wanted: Vec<&Path> = outputs.iter().map(|p| p.as_path()).collect();
        recorded.sort();
        wanted.sort();
        if recorded != wanted {
            return Err("its outputs changed".into());
        }
        for o in &self.outputs {
            match std::fs::metadata(&o.path) {
                Ok(m) if m.is_file() && m.len() == o.bytes => {}
                Ok(_) => {
                    return Err(format!(
                        "{} differs from the file it wrote",
                        o.path.display()
                    ))
                }
                Err(_) => return Err(format!("{} is missing", o.path.display())),
            }
        }
        Ok(())
    }
}

/// Notes of the form `<file>.ply: <message>` grouped by message, in
/// first-seen order: a message seen in one file keeps its file name, one seen
/// in several becomes `<message> (in N files)`.
fn group_notes(notes: &[String]) -> Vec<String> {
    let mut groups: Vec<(&str, &str, usize)> = Vec::new();
    for n in notes {
        let key = n.split_once(".ply: ").map_or(n.as_str(), |(_, msg)| msg);
        match groups.iter_mut().find(|(k, _, _)| *k == key) {
            Some((_, _, c)) => *c += 1,
            None => groups.push((key, n, 1)),
        }
    }
    groups
        .into_iter()
        .map(|(key, first, count)| {
            if count == 1 {
                first.to_string()
            } else {
                format!("{key} (in {count} files)")
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn notes_are_grouped_by_message() {
        let notes = vec![
            "/a/x.ply: range_grid: 5 elements".to_string(),
            "/a/y.ply: range_grid: 5 elements".to_string(),
            "merged output: property 'q' left out".to_string(),
            "/a/y.ply: dropped 3 of 9 points".to_string(),
        ];
        assert_eq!(
            group_notes(&notes),
            vec![
                "range_grid: 5 elements (in 2 files)",
                "merged output: property 'q' left out",
                "/a/y.ply: dropped 3 of 9 points"
            ]
        );
    }

    #[test]
    fn inter_scan_line_compares_like_for_like_pairs() {
        use crate::interscan::{InterScan, InterScanOptions, PairResidual};
        let scan = |medians: [Option<f64>; 2]| {
            let pairs: Vec<PairResidual> = medians
                .iter()
                .zip([(0, 1), (1, 0)])
                .map(|(&median, (a, b))| PairResidual {
                    a,
                    b,
                    samples: 100,
                    covered: 100,
                    median,
                })
                .collect();
            let counted: Vec<f64> = medians.iter().flatten().copied().collect();
            InterScan {
                overall: Some(counted.iter().sum::<f64>() / counted.len() as f64),
                per_scan: vec![None, None],
                spacing: vec![None, None],
                pairs_counted: counted.len(),
                pairs,
                options: InterScanOptions::default(),
            }
        };
        let change = |before, after, common_pairs, common_before, common_after| InterScanChange {
            before: scan(before),
            after: scan(after),
            common_pairs,
            common_before,
            common_after,
        };
        let c = change(
            [Some(2.0), Some(2.0)],
            [Some(1.0), Some(1.0)],
            2,
            Some(2.0),
            Some(1.0),
        );
        assert_eq!(
            inter_scan_line(&c, 0.5),
            "inter-scan residual 2.0000e0 → 1.0000e0 (0.500): median distance to the other scans' local planes, over 2 of 2 scan pairs (0.50 s)"
        );
        let c = change(
            [Some(2.0), None],
            [Some(1.0), Some(3.0)],
            1,
            Some(2.0),
            Some(1.0),
        );
        let line = inter_scan_line(&c, 0.5);
        assert!(line.contains("2.0000e0 → 2.0000e0 (1.000)"), "{line}");
        assert!(line.contains("over 1 → 2 of 2 scan pairs; 2.0000e0 → 1.0000e0 (0.500) over the 1 counted in both"), "{line}");
        let mut c = change(
            [Some(2.0), None],
            [Some(1.0), None],
            1,
            Some(2.0),
            Some(1.0),
        );
        c.before.overall = None;
        assert!(inter_scan_line(&c, 0.5).contains("not measured"));
    }

    fn run(statuses: &[JobStatus], interrupted: bool) -> RunReport {
        RunReport {
            version: "0".into(),
            config: None,
            threads: 1,
            interrupted,
            finished: true,
            jobs: statuses
                .iter()
                .enumerate()
                .map(|(i, &s)| JobEntry::new(&format!("j{i}"), s))
                .collect(),
            peak_rss_bytes: None,
        }
    }

    #[test]
    fn exit_codes_and_summary_counts() {
        use JobStatus::*;
        let r = run(&[Succeeded, Skipped], false);
        assert_eq!(r.exit_code(), 0);
        assert!(r
            .summary()
            .ends_with("1 of 2 jobs succeeded, 1 skipped (finished earlier)\n"));
        let r = run(&[Succeeded, Failed], false);
        assert_eq!(r.exit_code(), 1);
        let r = run(&[Succeeded, Failed, Interrupted, NotRun], true);
        assert_eq!(r.exit_code(), EXIT_INTERRUPTED);
        let s = r.summary();
        assert!(s.contains("job 'j2': INTERRUPTED before denoising"), "{s}");
        assert!(s.contains("job 'j3': not run"), "{s}");
        assert!(
            s.contains("1 of 4 jobs succeeded, 1 failed, 1 interrupted, 1 not run (interrupted; rerun with --skip-existing to finish)"),
            "{s}"
        );
        let json = serde_json::to_value(&r).unwrap();
        let names: Vec<&str> = json["jobs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|j| j["status"].as_str().unwrap())
            .collect();
        assert_eq!(names, ["succeeded", "failed", "interrupted", "not_run"]);
        for st in [Succeeded, Failed, Skipped, Interrupted, NotRun, Running] {
            assert_eq!(serde_json::to_value(st).unwrap(), st.as_str());
        }
    }

    #[test]
    fn earlier_reports_decide_what_is_finished() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("a.ply");
        std::fs::write(&out, b"12345").unwrap();
        let report = dir.path().join("r.json");
        assert!(read_previous(&report).unwrap().is_empty());
        let mut entry = JobEntry::new("a", JobStatus::Succeeded);
        entry.fingerprint = Some("f".into());
        entry.outputs = vec![OutputFile::of(&out).unwrap()];
        let mut failed = JobEntry::new("b", JobStatus::Failed);
        failed.fingerprint = Some("f".into());
        let mut r = run(&[], false);
        r.jobs = vec![entry, failed];
        std::fs::write(&report, serde_json::to_vec(&r).unwrap()).unwrap();
        let prev = read_previous(&report).unwrap();
        assert_eq!(prev.len(), 2);
        let (a, b) = (&prev[0].1, &prev[1].1);
        assert_eq!(a.finished("f", std::slice::from_ref(&out)), Ok(()));
        assert!(a
            .finished("g", std::slice::from_ref(&out))
            .unwrap_err()
            .contains("changed"));
        assert!(a
            .finished("f", &[])
            .unwrap_err()
            .contains("outputs changed"));
        assert!(b.finished("f", &[]).unwrap_err().contains("'failed'"));
        std::fs::write(&out, b"123").unwrap();
        assert!(a
            .finished("f", std::slice::from_ref(&out))
            .unwrap_err()
            .contains("differs"));
        std::fs::remove_file(&out).unwrap();
        assert!(a
            .finished("f", std::slice::from_ref(&out))
            .unwrap_err()
            .contains("missing"));
        std::fs::write(&report, b"[1, 2]").unwrap();
        assert!(read_previous(&report)
            .unwrap_err()
            .to_string()
            .contains("no `jobs` list"));
    }
}
