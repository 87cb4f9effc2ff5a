//! Argument parsing (clap), progress display and the run/check/denoise commands;
//! `synth` and `eval` live in their own files.

mod eval;
mod html;
mod synth;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use beltrami::io::config::{self, JobSpec, OutputSpec, ScanSource, ScanSpec};
use beltrami::io::{e57, las};
use beltrami::job;
use beltrami::params::{MoveDirection, NoiseSigma, Params, UpdateMode};
use beltrami::pipeline::{IterationStats, Observer};
use beltrami::report::{self, JobEntry, JobStatus, OutputFile, RunReport};
use beltrami::resources;
use beltrami::scanset::Pose;
use beltrami::shard::{self, Shard};

/// Writes a line to stderr, ignoring errors (a closed stderr must not panic the run).
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}

/// Writes text to stderr as it is, ignoring errors.
fn say_raw(text: &str) {
    use std::io::Write as _;
    let _ = std::io::stderr().write_all(text.as_bytes());
}

/// Denoise registered 3D scans of one object with the multi-scan patch-space Beltrami flow.
///
/// Every registered scan is resampled onto each point's local-frame grid as its own
/// channel; the flow's metric pools the gradients of all scans. A YAML config describes
/// scan sets (PLY files and their poses) and parameters; see docs/config.md.
#[derive(Debug, Parser)]
#[command(name = "beltrami", version, about, long_about = None)]
#[command(
    after_help = "Examples:\n  beltrami check configs/bunny.yaml\n  beltrami run configs/bunny.yaml --report out/report.json\n  beltrami denoise a.ply b.ply -o denoised.ply --sigma auto\n  beltrami denoise scans.e57 -o denoised.e57\n  beltrami denoise strips.laz -o denoised.laz\n\nExit codes: 0 all jobs succeeded, 1 some job failed, 2 usage or config error, 130 interrupted (SIGINT, SIGTERM, SIGHUP)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the jobs of a config file.
    Run(RunArgs),
    /// Stitch the partial results of `run --shard K/N` into the final outputs and one
    /// run report, once every work unit has them (docs/cluster.md).
    Merge(MergeArgs),
    /// Validate a config, its scan files and poses; print what would run; write nothing.
    Check(CheckArgs),
    /// Denoise scans without a config: PLY clouds already in one frame (one channel each),
    /// E57 files (each Data3D a channel, with its pose) or LAS/LAZ files (each
    /// point_source_id a channel).
    Denoise(DenoiseArgs),
    /// Make a registered scan set with known ground truth (a virtual range scanner).
    Synth(synth::SynthArgs),
    /// Measure a denoised cloud against ground truth (a mesh or a cloud).
    Eval(eval::EvalArgs),
}

#[derive(Debug, Args)]
struct Common {
    /// Worker threads (default: all cores). Results are identical for any count.
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// Write the run report as JSON to this file; rewritten when each job starts and ends,
    /// so it always says which jobs have finished (what --skip-existing reads).
    #[arg(long, value_name = "FILE.json")]
    report: Option<PathBuf>,
    /// Write the visual report to this file: one self-contained HTML page with renders
    /// before/after and plots per job (docs/report.md); written when the run ends.
    #[arg(long, value_name = "FILE.html")]
    html: Option<PathBuf>,
    /// No progress bar and no summary on stderr (errors are still printed).
    #[arg(long, short)]
    quiet: bool,
    /// Write ASCII PLY instead of binary little-endian.
    #[arg(long)]
    ascii: bool,
    /// Memory budget per job, e.g. 500M, 8G (powers of 1024). A job whose estimated
    /// memory (upper bound, docs/hardening.md) exceeds it fails before it starts.
    /// Without it, a job fails only if it cannot fit in the available memory even at
    /// the estimate's floor (Linux; no check elsewhere).
    #[arg(long, value_name = "SIZE", value_parser = parse_max_memory)]
    max_memory: Option<u64>,
}

fn parse_max_memory(text: &str) -> Result<u64, String> {
    resources::parse_size(text).map_err(|e| e.to_string())
}

#[derive(Debug, Args)]
struct RunArgs {
    /// The YAML config (docs/config.md).
    config: PathBuf,
    /// Run only the named job (repeatable).
    #[arg(long = "job", value_name = "NAME")]
    jobs: Vec<String>,
    /// Resume: skip jobs that the --report file of an earlier run records as finished
    /// (same config, parameters and input files; every output present). Needs --report.
    #[arg(long)]
    skip_existing: bool,
    /// Run only shard K of N: the work units (jobs, and each tile of a tiled job, in
    /// config order after --job) whose 0-based index modulo N is K − 1, writing partial
    /// results under `.beltrami-parts/` beside their outputs; `beltrami merge` makes the
    /// final outputs.
    #[arg(long, value_name = "K/N", value_parser = parse_shard)]
    shard: Option<Shard>,
    #[command(flatten)]
    common: Common,
}

fn parse_shard(text: &str) -> Result<Shard, String> {
    text.parse::<Shard>().map_err(|e| e.to_string())
}

#[derive(Debug, Args)]
struct MergeArgs {
    /// The YAML config the shards ran (docs/config.md).
    config: PathBuf,
    /// Merge only the named job (repeatable); as given to the shards' runs.
    #[arg(long = "job", value_name = "NAME")]
    jobs: Vec<String>,
    /// Write the final run report (the same JSON as `run --report`, so that a later
    /// `run --skip-existing` reads it) to this file.
    #[arg(long, value_name = "FILE.json")]
    report: Option<PathBuf>,
    /// As given to the shards' runs (part of the jobs' fingerprints).
    #[arg(long)]
    ascii: bool,
    /// No summary on stderr (errors are still printed).
    #[arg(long, short)]
    quiet: bool,
}

#[derive(Debug, Args)]
struct CheckArgs {
    /// The YAML config (docs/config.md).
    config: PathBuf,
    /// Check only the named job (repeatable).
    #[arg(long = "job", value_name = "NAME")]
    jobs: Vec<String>,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum UpdateArg {
    Own,
    Consensus,
}

#[derive(Debug, Args)]
struct DenoiseArgs {
    /// Input files: PLY (one channel each, all in the same frame), E57 (each Data3D one
    /// channel, posed by its pose), LAS/LAZ (each point_source_id one channel).
    #[arg(required = true, value_name = "IN.ply|IN.e57|IN.las|IN.laz")]
    inputs: Vec<PathBuf>,
    /// Output with all input points, denoised: PLY (world frame, merged), E57 (one Data3D
    /// per scan, as read) or LAS/LAZ (the input records, as read), by its extension.
    #[arg(short, long, value_name = "OUT.ply|OUT.e57|OUT.las|OUT.laz")]
    output: PathBuf,
    /// Noise level σ in world units, or `auto` to estimate it.
    #[arg(
        long,
        value_name = "S|auto",
        default_value = "auto",
        allow_hyphen_values = true
    )]
    sigma: String,
    /// Iterations (the smoothing strength).
    #[arg(long, value_name = "T")]
    iterations: Option<usize>,
    /// Edge weight β (dimensionless).
    #[arg(long, value_name = "B", allow_hyphen_values = true)]
    beta: Option<f64>,
    /// Update mode.
    #[arg(long, value_enum)]
    update: Option<UpdateArg>,
    #[command(flatten)]
    common: Common,
}

/// Runs the CLI and returns the process exit code.
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { 2 } else { 0 };
        }
    };
    let result = match cli.command {
        Command::Run(a) => run(a),
        Command::Merge(a) => merge(a),
        Command::Check(a) => check(a),
        Command::Denoise(a) => denoise(a),
        Command::Synth(a) => synth::run(a),
        Command::Eval(a) => eval::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            say!("error: {e:#}");
            2
        }
    }
}

fn init_threads(n: Option<usize>) -> Result<usize> {
    if let Some(n) = n {
        if n == 0 {
            bail!("--threads must be at least 1");
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("cannot set up the thread pool")?;
    }
    Ok(rayon::current_num_threads())
}

fn select_jobs(cfg: &config::Config, names: &[String]) -> Result<Vec<JobSpec>> {
    for n in names {
        if !cfg.jobs.iter().any(|j| &j.name == n) {
            let known: Vec<&str> = cfg.jobs.iter().map(|j| j.name.as_str()).collect();
            bail!(
                "{}: no job named '{n}' (jobs: {})",
                cfg.path.display(),
                known.join(", ")
            );
        }
    }
    Ok(cfg
        .jobs
        .iter()
        .filter(|j| names.is_empty() || names.contains(&j.name))
        .cloned()
        .collect())
}

fn run(a: RunArgs) -> Result<i32> {
    if a.skip_existing && a.common.report.is_none() {
        bail!("--skip-existing needs --report FILE: the report of the earlier run records which jobs finished");
    }
    if let Some(s) = a.shard {
        if a.skip_existing {
            bail!("--shard {s}: --skip-existing does not apply (rerun a shard to redo its units)");
        }
        if a.common.html.is_some() {
            bail!("--shard {s}: --html is not supported with --shard");
        }
    }
    let cfg = config::load_config(&a.config)?;
    let mut jobs = select_jobs(&cfg, &a.jobs)?;
    let threads = init_threads(a.common.threads)?;
    let mut sharded = None;
    if let Some(s) = a.shard {
        let units = shard::units(&jobs)?;
        // Per job with units in this shard: the whole job (None) or its tiles here.
        let mut picked: Vec<(usize, Option<Vec<shard::TileUnit>>)> = Vec::new();
        for u in units.iter().filter(|u| s.selects(u)) {
            match (u.tile, picked.last_mut()) {
                (Some(t), Some((j, Some(tiles)))) if *j == u.job => tiles.push(t),
                (t, _) => picked.push((u.job, t.map(|t| vec![t]))),
            }
        }
        if !a.common.quiet {
            let names: Vec<String> = picked
                .iter()
                .map(|(j, tiles)| match tiles {
                    None => format!("'{}'", jobs[*j].name),
                    Some(t) => format!(
                        "'{}' (tiles {} of {})",
                        jobs[*j].name,
                        t.iter()
                            .map(|t| t.index.to_string())
                            .collect::<Vec<_>>()
                            .join(", "),
                        t[0].tiles
                    ),
                })
                .collect();
            let mine = units.iter().filter(|u| s.selects(u)).count();
            say!(
                "shard {s}: {} of {} work units{}{}",
                mine,
                units.len(),
                if names.is_empty() { "" } else { ": jobs " },
                names.join(", ")
            );
        }
        let (selected, tiles): (Vec<JobSpec>, Vec<_>) = picked
            .into_iter()
            .map(|(j, t)| (jobs[j].clone(), t))
            .unzip();
        jobs = selected;
        sharded = Some(Sharded { shard: s, tiles });
    }
    run_jobs(
        Some(cfg.path.clone()),
        &jobs,
        &a.common,
        threads,
        a.skip_existing,
        sharded.as_ref(),
    )
}

/// A sharded run's selection: per job run, `None` (the whole job is a unit of this shard)
/// or the tiles of it that are.
struct Sharded {
    shard: Shard,
    tiles: Vec<Option<Vec<shard::TileUnit>>>,
}

/// `beltrami merge`: checks every unit's partial results (nothing written when one is
/// missing), then writes the final outputs and, with `--report`, the run report.
fn merge(a: MergeArgs) -> Result<i32> {
    let cfg = config::load_config(&a.config)?;
    let jobs = select_jobs(&cfg, &a.jobs)?;
    if let Some(path) = &a.report {
        check_report_path(path, Some(&cfg.path), &jobs)?;
    }
    let ready = match shard::plan_merge(&jobs, a.ascii) {
        Ok(r) => r,
        Err(e @ shard::ShardError::Incomplete { .. }) => {
            say!("error: {}: {e}", cfg.path.display());
            return Ok(1);
        }
        Err(e) => return Err(e.into()),
    };
    let entries = shard::commit_merge(&jobs, &ready, a.ascii)?;
    let report = RunReport {
        version: env!("CARGO_PKG_VERSION").to_string(),
        config: Some(cfg.path.clone()),
        threads: rayon::current_num_threads(),
        interrupted: false,
        finished: true,
        jobs: Vec::new(),
        peak_rss_bytes: peak_rss_bytes(),
    };
    if let Some(path) = &a.report {
        let mut json = serde_json::to_value(&report).context("cannot encode the report")?;
        json["jobs"] = serde_json::Value::Array(entries.clone());
        write_json(path, &json, "report")?;
    }
    if !a.quiet {
        for e in &entries {
            for o in e["outputs"].as_array().into_iter().flatten() {
                say!(
                    "job '{}': wrote {}",
                    e["name"].as_str().unwrap_or("?"),
                    o["path"].as_str().unwrap_or("?")
                );
            }
        }
        say!(
            "merged {} of {} work units ({} jobs)",
            ready.len(),
            ready.len(),
            jobs.len()
        );
    }
    Ok(0)
}

/// Set by the first SIGINT/SIGTERM/SIGHUP: no new job starts.
static CANCEL: AtomicBool = AtomicBool::new(false);
/// Signals received.
static SIGNALS: AtomicUsize = AtomicUsize::new(0);

/// Installs the interruption handler (once per process). The first signal sets
/// [`CANCEL`]: the current job finishes (its outputs are written if its computation was
/// under way; a job still reading its scans is abandoned) and no later job starts. A
/// second signal removes every temporary file being written and exits with 130 at once.
fn install_interrupt_handler() {
    let result = ctrlc::set_handler(|| {
        let n = SIGNALS.fetch_add(1, Ordering::SeqCst) + 1;
        CANCEL.store(true, Ordering::SeqCst);
        if n == 1 {
            say!(
                "\nbeltrami: interrupted: finishing the current job, then stopping (no further job starts); interrupt again to stop at once and lose the current job"
            );
        } else {
            let removed = beltrami::io::atomic::abandon_all();
            say!(
                "beltrami: stopped at once ({removed} temporary files removed); jobs finished before are complete"
            );
            std::process::exit(report::EXIT_INTERRUPTED);
        }
    });
    if let Err(e) = result {
        say!("warning: cannot handle interruptions (Ctrl-C stops at once): {e}");
    }
}

/// Refuses a report path that is an input, an output or the config of a job.
fn check_report_path(path: &Path, config: Option<&Path>, jobs: &[JobSpec]) -> Result<()> {
    check_path("--report", path, config, jobs)
}

/// Refuses a path given to `flag` that is an input, an output or the config of a job.
fn check_path(flag: &str, path: &Path, config: Option<&Path>, jobs: &[JobSpec]) -> Result<()> {
    let mut files: Vec<(PathBuf, &str)> = Vec::new();
    if let Some(c) = config {
        files.push((c.to_path_buf(), "the config"));
    }
    for spec in jobs {
        files.extend(spec.scans.iter().map(|s| (s.path.clone(), "an input scan")));
        files.extend(
            job::output_paths(spec)
                .into_iter()
                .map(|p| (p, "an output")),
        );
    }
    for (f, what) in files {
        if job::same_file(path, &f) {
            bail!(
                "{flag} {}: is {what} ({}); refusing to overwrite it",
                path.display(),
                f.display()
            );
        }
    }
    Ok(())
}

fn run_jobs(
    config: Option<PathBuf>,
    jobs: &[JobSpec],
    common: &Common,
    threads: usize,
    skip_existing: bool,
    sharded: Option<&Sharded>,
) -> Result<i32> {
    let shard = sharded.map(|s| s.shard);
    if let Some(path) = &common.report {
        check_report_path(path, config.as_deref(), jobs)?;
    }
    let mut visuals = html::Visuals::new(common, config.as_deref(), jobs)?;
    let previous = match (&common.report, skip_existing) {
        (Some(path), true) => report::read_previous(path)?,
        _ => Vec::new(),
    };
    install_interrupt_handler();
    let mut report = RunReport {
        version: env!("CARGO_PKG_VERSION").to_string(),
        config,
        threads,
        interrupted: false,
        finished: false,
        jobs: jobs
            .iter()
            .map(|j| JobEntry::new(&j.name, JobStatus::NotRun))
            .collect(),
        peak_rss_bytes: None,
    };
    let show = !common.quiet && std::io::stderr().is_terminal();
    let options = job::RunOptions {
        ascii: common.ascii,
        max_memory: common.max_memory,
        cancel: Some(&CANCEL),
        keep_points: visuals.wanted(),
        parts: shard.is_some(),
    };
    for (i, spec) in jobs.iter().enumerate() {
        if CANCEL.load(Ordering::SeqCst) {
            break;
        }
        let fingerprint = job::fingerprint(spec, common.ascii);
        if let Some((_, prev)) = previous.iter().find(|(n, _)| *n == spec.name) {
            match prev.finished(&fingerprint, &job::output_paths(spec)) {
                Ok(()) => {
                    let entry = &mut report.jobs[i];
                    entry.status = JobStatus::Skipped;
                    entry.fingerprint = Some(fingerprint);
                    entry.outputs = prev.outputs.clone();
                    entry.previous = Some(prev.entry.clone());
                    continue;
                }
                Err(why) => {
                    if !common.quiet && prev.status != "not_run" {
                        say!("job '{}': running again: {why}", spec.name);
                    }
                }
            }
        }
        report.jobs[i].status = JobStatus::Running;
        update_report(common, &report);
        let observer = BarObserver::new(&spec.name, show);
        let clock = Instant::now();
        let tile_units = sharded
            .and_then(|s| s.tiles.get(i))
            .and_then(|t| t.as_deref());
        if let (Some(sh), Some(tiles)) = (sharded, tile_units) {
            // Tiles of a tiled job: each writes its own part file and partial report.
            let result = shard::run_tiles(spec, sh.shard, tiles, &fingerprint, &options, &observer);
            observer.finish();
            let seconds = clock.elapsed().as_secs_f64();
            report.jobs[i] = match result {
                Ok(parts) => JobEntry {
                    seconds,
                    fingerprint: Some(fingerprint),
                    outputs: parts
                        .iter()
                        .filter_map(|p| OutputFile::of(p).ok())
                        .collect(),
                    ..JobEntry::new(&spec.name, JobStatus::Succeeded)
                },
                Err(shard::ShardError::Job { source, .. })
                    if matches!(*source, job::JobError::Interrupted) =>
                {
                    JobEntry {
                        seconds,
                        error: Some(source.to_string()),
                        ..JobEntry::new(&spec.name, JobStatus::Interrupted)
                    }
                }
                Err(e) => {
                    let msg = format!("{:#}", anyhow::Error::new(e));
                    say!("error: job '{}': {msg}", spec.name);
                    JobEntry {
                        error: Some(msg),
                        seconds,
                        fingerprint: Some(fingerprint),
                        ..JobEntry::new(&spec.name, JobStatus::Failed)
                    }
                }
            };
            update_report(common, &report);
            continue;
        }
        let mut result = job::run_job_with(spec, &options, &observer);
        observer.finish();
        let seconds = clock.elapsed().as_secs_f64();
        if let Ok(r) = &mut result {
            visuals.take(i, r);
        }
        report.jobs[i] = match result {
            Ok(r) => JobEntry {
                status: JobStatus::Succeeded,
                seconds,
                fingerprint: Some(fingerprint),
                outputs: r
                    .outputs
                    .iter()
                    .filter_map(|p| OutputFile::of(p).ok())
                    .collect(),
                report: Some(r),
                ..JobEntry::new(&spec.name, JobStatus::Succeeded)
            },
            Err(job::JobError::Interrupted) => JobEntry {
                seconds,
                error: Some(job::JobError::Interrupted.to_string()),
                ..JobEntry::new(&spec.name, JobStatus::Interrupted)
            },
            Err(e) => {
                let msg = format!("{:#}", anyhow::Error::new(e));
                say!("error: job '{}': {msg}", spec.name);
                JobEntry {
                    error: Some(msg),
                    seconds,
                    fingerprint: Some(fingerprint),
                    ..JobEntry::new(&spec.name, JobStatus::Failed)
                }
            }
        };
        if let (Some(s), JobStatus::Succeeded | JobStatus::Failed) = (shard, report.jobs[i].status)
        {
            let fingerprint = report.jobs[i].fingerprint.clone().unwrap_or_default();
            if let Err(e) = shard::write_part_report(spec, s, &fingerprint, &report.jobs[i]) {
                let msg = format!("{:#}", anyhow::Error::new(e));
                say!("error: job '{}': {msg}", spec.name);
                let entry = &mut report.jobs[i];
                entry.status = JobStatus::Failed;
                entry.error = Some(msg);
            }
        }
        update_report(common, &report);
    }
    report.interrupted = CANCEL.load(Ordering::SeqCst);
    report.finished = true;
    report.peak_rss_bytes = peak_rss_bytes();
    if let Some(path) = &common.report {
        write_json(path, &report, "report")?;
    }
    visuals.write(&report)?;
    if !common.quiet {
        say_raw(&report.summary());
    }
    Ok(report.exit_code())
}

/// Rewrites the report file during the run (atomically), so it always says which jobs
/// have finished; a failure is a warning here (the final write reports it as an error).
fn update_report(common: &Common, report: &RunReport) {
    if let Some(path) = &common.report {
        if let Err(e) = write_json(path, report, "report") {
            say!("warning: {e:#}");
        }
    }
}

/// The process's peak resident set size from `/proc/self/status` (`VmHWM`), bytes.
fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Writes `value` as pretty JSON through a temporary file renamed into place,
/// creating the folder if needed; `what` names it in errors.
pub(crate) fn write_json<T: serde::Serialize>(path: &Path, value: &T, what: &str) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create folder", dir.display()))?;
    }
    beltrami::io::atomic::write_atomically(path, |w| {
        serde_json::to_writer_pretty(&mut *w, value).map_err(std::io::Error::other)?;
        std::io::Write::write_all(w, b"\n")
    })
    .with_context(|| format!("{}: cannot write the {what}", path.display()))
}

fn check(a: CheckArgs) -> Result<i32> {
    let cfg = config::load_config(&a.config)?;
    let jobs = select_jobs(&cfg, &a.jobs)?;
    let mut failed = 0;
    for spec in &jobs {
        println!("job '{}':", spec.name);
        let mut notes = Vec::new();
        let loaded = job::check_outputs(spec).and_then(|_| job::load_scans(spec, &mut notes));
        match loaded {
            Ok(scans) => {
                for (i, s) in scans.iter().enumerate() {
                    let t = &s.pose.translation;
                    println!(
                        "  scan {i} '{}': {} ({} points{}), pose t = ({:.6}, {:.6}, {:.6}){}",
                        s.name,
                        s.path.display(),
                        s.world.len(),
                        if s.dropped_non_finite > 0 {
                            format!(", {} non-finite dropped", s.dropped_non_finite)
                        } else {
                            String::new()
                        },
                        t.x,
                        t.y,
                        t.z,
                        if spec.targets.contains(&i) {
                            ", denoised"
                        } else {
                            ", channel only"
                        },
                    );
                }
                let p = &spec.params;
                println!(
                    "  params: noise_sigma {}, k_min {}, k_max {}, grid {}/{} {:?}, beta {}, dt {}, iterations {}, update {:?}, fidelity {}",
                    match p.noise_sigma {
                        NoiseSigma::Given(s) => format!("{s}"),
                        NoiseSigma::Auto => "auto".into(),
                    },
                    p.neighbors.k_min,
                    p.neighbors.k_max,
                    p.grid.size,
                    p.grid.window,
                    p.grid.interpolation,
                    p.flow.beta,
                    p.flow.dt,
                    p.flow.iterations,
                    p.flow.update,
                    p.flow.fidelity
                );
                for o in job::output_paths(spec) {
                    println!("  would write {}", o.display());
                }
                for n in notes {
                    println!("  note: {n}");
                }
            }
            Err(e) => {
                failed += 1;
                println!("  error: {:#}", anyhow::Error::new(e));
            }
        }
    }
    println!("{} of {} jobs would run", jobs.len() - failed, jobs.len());
    Ok(if failed == 0 { 0 } else { 1 })
}

fn denoise(a: DenoiseArgs) -> Result<i32> {
    let mut params = Params::default();
    params.noise_sigma = if a.sigma == "auto" {
        NoiseSigma::Auto
    } else {
        NoiseSigma::Given(a.sigma.parse().with_context(|| {
            format!(
                "--sigma: expected a number of world units or `auto`, got '{}'",
                a.sigma
            )
        })?)
    };
    if let Some(t) = a.iterations {
        params.flow.iterations = t;
    }
    if let Some(b) = a.beta {
        params.flow.beta = b;
    }
    if let Some(u) = a.update {
        params.flow.update = match u {
            UpdateArg::Own => UpdateMode::Own,
            UpdateArg::Consensus => UpdateMode::Consensus,
        };
    }
    let problems = params.problems();
    if !problems.is_empty() {
        let lines: Vec<String> = problems
            .iter()
            .map(|p| format!("{}: expected {}", p.field, p.expected))
            .collect();
        bail!("invalid parameters:\n  {}", lines.join("\n  "));
    }
    let mut scans: Vec<ScanSpec> = Vec::new();
    for p in &a.inputs {
        // (name, pose, source) of each scan the file holds
        let found: Vec<(String, Pose, ScanSource)> = if has_extension(p, "e57") {
            e57::list_scans(p)?
                .into_iter()
                .map(|s| (s.name, s.pose, ScanSource::E57 { index: s.index }))
                .collect()
        } else if las::is_las_path(p) {
            let file = las::read_file(p)?;
            las::point_source_ids(&file)
                .into_iter()
                .map(|(id, _)| {
                    (
                        las::strip_name(p, id),
                        Pose::identity(),
                        ScanSource::Las {
                            point_source_id: Some(id),
                        },
                    )
                })
                .collect()
        } else {
            let stem = p
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "scan".into());
            vec![(stem, Pose::identity(), ScanSource::Ply)]
        };
        for (stem, pose, source) in found {
            let mut name = stem.clone();
            let mut k = 2;
            while scans.iter().any(|s| s.name == name) {
                name = format!("{stem}-{k}");
                k += 1;
            }
            scans.push(ScanSpec {
                name,
                path: p.clone(),
                pose,
                weight: None,
                noise_sigma: None,
                source,
            });
        }
    }
    // LAS strips carry no sensor position (their pose's translation is the world origin):
    // move along the normal rather than along a line of sight from there.
    if scans
        .iter()
        .all(|s| matches!(s.source, ScanSource::Las { .. }))
    {
        params.flow.direction = MoveDirection::Normal;
    }
    let (merged, e57_out, las_out) = if has_extension(&a.output, "e57") {
        (None, Some(a.output.clone()), None)
    } else if las::is_las_path(&a.output) {
        (None, None, Some(a.output.clone()))
    } else {
        (Some(a.output.clone()), None, None)
    };
    let spec = JobSpec {
        name: "denoise".into(),
        targets: (0..scans.len()).collect(),
        scans,
        output: OutputSpec {
            merged,
            per_scan_dir: None,
            ascii: a.common.ascii,
            poses: None,
            e57: e57_out,
            las: las_out,
        },
        params,
        notes: Vec::new(),
        tiles: None,
    };
    job::check_outputs(&spec)?;
    let threads = init_threads(a.common.threads)?;
    run_jobs(None, &[spec], &a.common, threads, false, None)
}

/// Whether `path` ends in `.<ext>` (any case).
fn has_extension(path: &Path, ext: &str) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

/// Progress bar on a terminal; nothing otherwise.
struct BarObserver {
    bar: Option<ProgressBar>,
}

impl BarObserver {
    fn new(job: &str, show: bool) -> Self {
        let bar = show.then(|| {
            let bar = ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::stderr());
            let style = ProgressStyle::with_template(
                "{prefix} [{bar:30}] {pos}/{len} point updates, {msg} ({elapsed}, eta {eta})",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
            bar.set_style(style);
            bar.set_prefix(job.to_string());
            bar
        });
        BarObserver { bar }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

impl Observer for BarObserver {
    fn phase(&self, name: &str) {
        if let Some(b) = &self.bar {
            b.set_message(name.to_string());
        }
    }
    fn progress(&self, done: u64, total: u64) {
        if let Some(b) = &self.bar {
            b.set_length(total);
            b.set_position(done);
        }
    }
    fn iteration(&self, stats: &IterationStats) {
        if let Some(b) = &self.bar {
            b.set_message(format!(
                "after iteration {}: mean |δ| {:.2e}",
                stats.iteration, stats.mean_abs_delta
            ));
        }
    }
}
