//! `--html FILE`: renders each finished job's points as soon as it ends (so only the
//! encoded images are kept), and writes the page when the run ends.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};

use beltrami::io::config::JobSpec;
use beltrami::job::JobReport;
use beltrami::report::html::{self, JobVisual};
use beltrami::report::RunReport;

use super::Common;

/// The renders of the jobs run so far, by job index.
pub(crate) struct Visuals {
    path: Option<PathBuf>,
    jobs: Vec<Option<JobVisual>>,
}

impl Visuals {
    /// Checks the `--html` path (not an input, output or config of a job, nor the
    /// `--report` file).
    pub(crate) fn new(common: &Common, config: Option<&Path>, jobs: &[JobSpec]) -> Result<Self> {
        if let Some(path) = &common.html {
            super::check_path("--html", path, config, jobs)?;
            if let Some(r) = common
                .report
                .as_deref()
                .filter(|r| beltrami::job::same_file(path, r))
            {
                bail!(
                    "--html {}: is the --report file ({}); give them different names",
                    path.display(),
                    r.display()
                );
            }
        }
        Ok(Visuals {
            path: common.html.clone(),
            jobs: vec![None; jobs.len()],
        })
    }

    /// Whether jobs should keep their points for the report.
    pub(crate) fn wanted(&self) -> bool {
        self.path.is_some()
    }

    /// Renders job `i`'s points and drops them from its report.
    pub(crate) fn take(&mut self, i: usize, report: &mut JobReport) {
        if let (Some(points), Some(slot)) = (report.points.take(), self.jobs.get_mut(i)) {
            let clock = Instant::now();
            *slot = html::job_visual(&points).map(|mut v| {
                v.render_s = clock.elapsed().as_secs_f64();
                v
            });
        }
    }

    /// Writes the page (atomically, creating the folder), when `--html` was given.
    pub(crate) fn write(&self, report: &RunReport) -> Result<()> {
        let Some(path) = &self.path else {
            return Ok(());
        };
        let page = html::html(report, &self.jobs);
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("{}: cannot create folder", dir.display()))?;
        }
        beltrami::io::atomic::write_atomically(path, |w| {
            std::io::Write::write_all(w, page.as_bytes())
        })
        .with_context(|| format!("{}: cannot write the HTML report", path.display()))
    }
}
