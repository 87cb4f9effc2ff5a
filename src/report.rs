//! The run report: what each job of a run read, derived, did and wrote,
//! serialised as JSON (`--report FILE.json`) and summarised for people.

use std::fmt::Write as _;
use std::path::PathBuf;

use serde::Serialize;

use crate::job::JobReport;

/// Outcome of one job.
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JobStatus {
    /// All outputs written.
    Succeeded,
    /// The job failed; nothing it would have written is left half-done.
    Failed,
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
    /// Jobs in run order.
    pub jobs: Vec<JobEntry>,
    /// Peak resident memory of the process so far, bytes, as the OS reports it
    /// (Linux `VmHWM`; absent elsewhere).
    pub peak_rss_bytes: Option<u64>,
}

impl RunReport {
    /// Whether every job succeeded.
    pub fn all_succeeded(&self) -> bool {
        self.jobs
            .iter()
            .all(|j| matches!(j.status, JobStatus::Succeeded))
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
                    }
                    for o in &r.outputs {
                        let _ = writeln!(s, "  wrote {}", o.display());
                    }
                    for note in group_notes(&r.notes) {
                        let _ = writeln!(s, "  note: {note}");
                    }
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
        let ok = self
            .jobs
            .iter()
            .filter(|j| matches!(j.status, JobStatus::Succeeded))
            .count();
        let _ = writeln!(s, "{ok} of {} jobs succeeded", self.jobs.len());
        s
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
}
