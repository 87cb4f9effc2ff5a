//! Sharded runs (`beltrami run CONFIG --shard K/N`) and their merge (`beltrami merge`).
//!
//! A run's work is a list of **work units** ([`units`]), numbered from 0 in config order
//! (after `--job` selection). Shard `K/N` runs the units whose index modulo `N` is
//! `K − 1`, so `N` processes (a Slurm array) together run every unit once.
//!
//! A sharded run writes nothing final: each output of a unit goes to its **part file**
//! ([`part_path`]: `<output's folder>/.beltrami-parts/<output's file name>`), and when
//! the unit has finished, its **partial report** ([`part_report_path`]) records the
//! unit's fingerprint ([`crate::job::fingerprint`]), each part's size and content hash,
//! and the unit's run-report entry. Parts are keyed by the outputs, not by `K/N`, so a
//! unit can be rerun alone, with any `N`. [`plan_merge`] checks that every unit has a
//! current, complete partial report (same config, parameters, input files and
//! encoding) and [`commit_merge`] copies the parts to the final outputs, all staged
//! first and renamed into place only when every copy is complete
//! ([`crate::io::atomic`]). The parts are kept, so a merge can be repeated.

use std::fmt;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::io::atomic;
use crate::io::config::JobSpec;
use crate::job::{self, Fnv1a, JobError, RunOptions, TiledJob};
use crate::pipeline::{Observer, Silent, TileResult};
use crate::report::{JobEntry, JobStatus, OutputFile};
use crate::tiles::{self, Cell, TileReport};

/// The hidden folder, beside a job's outputs, that holds their part files.
pub const PARTS_DIR: &str = ".beltrami-parts";

/// `format` of a partial report, so that other JSON files are not taken for one.
pub const PART_FORMAT: &str = "beltrami-partial-report/1";

/// Why a shard could not be parsed, a partial report written or a merge made.
#[derive(Debug, thiserror::Error)]
pub enum ShardError {
    /// `--shard` is not two whole numbers `K/N`.
    #[error("--shard: expected K/N with whole numbers 1 ≤ K ≤ N (e.g. 2/8), got '{text}'")]
    Syntax {
        /// What was given.
        text: String,
    },
    /// `K` or `N` is out of range.
    #[error("--shard {k}/{n}: {why}")]
    Range {
        /// The shard's number.
        k: u64,
        /// The shard count.
        n: u64,
        /// What is wrong.
        why: &'static str,
    },
    /// A part file or partial report could not be read or written.
    #[error("{}: {what}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// The cause.
        source: std::io::Error,
    },
    /// A tiled job's tiles cannot be listed (its scans cannot be read), so the run's work
    /// units cannot be numbered.
    #[error("job '{job}': cannot list its tiles (the work units of a sharded run): {source}")]
    Layout {
        /// The job.
        job: String,
        /// Why its scans could not be read.
        source: Box<JobError>,
    },
    /// A tiled job's tiles differ from the ones the work units were listed with (its
    /// planning pass and [`units`] disagree: a bug).
    #[error("job '{job}': its planning pass cut {found} tiles, the work units list {listed}")]
    TilesChanged {
        /// The job.
        job: String,
        /// Tiles the planning pass found.
        found: usize,
        /// Tiles the units list.
        listed: usize,
    },
    /// A tile unit's job failed (its planning pass or its tile), or a tiled job's merge
    /// could not assemble its outputs.
    #[error("{source}")]
    Job {
        /// The job.
        job: String,
        /// The cause.
        source: Box<JobError>,
    },
    /// A tile's part file is not a tile result of this version.
    #[error("{}: {source}", path.display())]
    TileFormat {
        /// The part file.
        path: PathBuf,
        /// The cause.
        source: tiles::TileFormatError,
    },
    /// Some units have no current, complete partial results; nothing was written.
    #[error("{}", incomplete_message(problems, *units))]
    Incomplete {
        /// One entry per unit that cannot be merged.
        problems: Vec<UnitProblem>,
        /// Units in the merge.
        units: usize,
    },
}

fn incomplete_message(problems: &[UnitProblem], units: usize) -> String {
    let mut s = format!(
        "cannot merge: {} of {units} work units have no usable partial results (nothing written); run their shards (again):",
        problems.len()
    );
    for p in problems {
        s.push_str(&format!("\n  {p}"));
    }
    s
}

/// One shard of a run: the `k`-th (1-based) of `n`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This shard's number, 1 ≤ k ≤ n.
    pub k: usize,
    /// The number of shards.
    pub n: usize,
}

impl FromStr for Shard {
    type Err = ShardError;

    /// Parses `K/N` (whitespace around the numbers allowed).
    fn from_str(text: &str) -> Result<Shard, ShardError> {
        let syntax = || ShardError::Syntax {
            text: text.to_string(),
        };
        let (k, n) = text.split_once('/').ok_or_else(syntax)?;
        let number = |s: &str| {
            let s = s.trim();
            if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) {
                return Err(syntax());
            }
            s.parse::<u64>().map_err(|_| syntax())
        };
        let (k, n) = (number(k)?, number(n)?);
        let range = |why| ShardError::Range { k, n, why };
        if n == 0 {
            return Err(range("N (the number of shards) must be at least 1"));
        }
        if k == 0 {
            return Err(range("K counts from 1 (the first shard is 1/N)"));
        }
        if k > n {
            return Err(range("K must not exceed N"));
        }
        let k = usize::try_from(k).map_err(|_| range("too large"))?;
        let n = usize::try_from(n).map_err(|_| range("too large"))?;
        Ok(Shard { k, n })
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.k, self.n)
    }
}

impl Shard {
    /// Whether this shard runs `unit`: its index modulo `n` is `k − 1`.
    pub fn selects(&self, unit: &Unit) -> bool {
        unit.index % self.n == self.k - 1
    }
}

/// One work unit of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Unit {
    /// Its 0-based index among the run's units (what `--shard` divides).
    pub index: usize,
    /// The job it belongs to: an index into the run's (selected) jobs.
    pub job: usize,
    /// The tile it is, in a tiled job; `None`: the whole (untiled) job.
    pub tile: Option<TileUnit>,
}

/// A tile of a tiled job as a work unit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TileUnit {
    /// Its index among the job's tiles (ascending cells, as in the run report).
    pub index: usize,
    /// Its cell.
    pub cell: Cell,
    /// The job's tiles.
    pub tiles: usize,
}

/// The work units of a run over `jobs` (the config's jobs in config order, after `--job`
/// selection), in order: an untiled job is one unit, a tiled job one unit per non-empty
/// tile (ascending cells), in place. A config without tiled jobs numbers its units as
/// its jobs.
///
/// This is the one place that enumerates units; `--shard` and `merge` follow it. A tiled
/// job's tiles need its scans' positions: they are read (no flow) to find the cells.
///
/// # Errors
///
/// [`ShardError::Layout`] when a tiled job's scans cannot be read.
pub fn units(jobs: &[JobSpec]) -> Result<Vec<Unit>, ShardError> {
    let mut out = Vec::new();
    for (j, spec) in jobs.iter().enumerate() {
        match spec.tiles {
            None => out.push(Unit {
                index: out.len(),
                job: j,
                tile: None,
            }),
            Some(t) => {
                let cells = tiles::job_cells(spec, t.size).map_err(|e| ShardError::Layout {
                    job: spec.name.clone(),
                    source: Box::new(e),
                })?;
                for (index, &cell) in cells.iter().enumerate() {
                    out.push(Unit {
                        index: out.len(),
                        job: j,
                        tile: Some(TileUnit {
                            index,
                            cell,
                            tiles: cells.len(),
                        }),
                    });
                }
            }
        }
    }
    Ok(out)
}

/// The part file of the output `output`: `<its folder>/.beltrami-parts/<its file name>`.
/// In the output's own folder's subfolder, so it lives on the same file system.
pub fn part_path(output: &Path) -> PathBuf {
    let dir = output.parent().unwrap_or(Path::new(""));
    match output.file_name() {
        Some(name) => dir.join(PARTS_DIR).join(name),
        None => dir.join(PARTS_DIR).join("output"),
    }
}

/// The partial report of the unit that is the job `spec`: beside the part file of its
/// first output, `<first output's folder>/.beltrami-parts/<its file name>.unit.json`.
pub fn part_report_path(spec: &JobSpec) -> PathBuf {
    beside_first_part(spec, ".unit.json")
}

/// `<first output's folder>/.beltrami-parts/<its file name><suffix>`.
fn beside_first_part(spec: &JobSpec, suffix: &str) -> PathBuf {
    let first = job::output_paths(spec)
        .into_iter()
        .next()
        .unwrap_or_else(|| PathBuf::from(&spec.name));
    let part = part_path(&first);
    let mut name = part
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(suffix);
    part.with_file_name(name)
}

/// `tile_X_Y_Z`: a tile's cell in its file names.
fn tile_tag(cell: Cell) -> String {
    format!("tile_{}_{}_{}", cell[0], cell[1], cell[2])
}

/// The part file of the tile `cell` of the tiled job `spec` (its interior's results,
/// [`tiles::write_result`]): beside the part of the job's first output,
/// `<…>/.beltrami-parts/<first output's file name>.tile_X_Y_Z.bin`.
pub fn tile_part_path(spec: &JobSpec, cell: Cell) -> PathBuf {
    beside_first_part(spec, &format!(".{}.bin", tile_tag(cell)))
}

/// The partial report of the tile `cell` of `spec`:
/// `<…>/.beltrami-parts/<first output's file name>.tile_X_Y_Z.unit.json`.
pub fn tile_report_path(spec: &JobSpec, cell: Cell) -> PathBuf {
    beside_first_part(spec, &format!(".{}.unit.json", tile_tag(cell)))
}

/// One part file, as its partial report records it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PartFile {
    /// The final output it becomes.
    pub output: PathBuf,
    /// The part file.
    pub part: PathBuf,
    /// Its size in bytes.
    pub bytes: u64,
    /// FNV-1a 64 of its contents, hexadecimal.
    pub hash: String,
}

/// What a sharded run records about one unit (`<…>.unit.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PartReport {
    /// [`PART_FORMAT`].
    pub format: String,
    /// `beltrami` version that wrote it.
    pub version: String,
    /// The job's name.
    pub job: String,
    /// The unit's fingerprint ([`job::fingerprint`]): config, parameters, input files,
    /// encoding and version.
    pub fingerprint: String,
    /// The shard that ran it (for people; merge does not need it).
    pub shard: String,
    /// The unit's outcome (`succeeded` or `failed`).
    pub status: String,
    /// Its part files (none when it failed).
    pub parts: Vec<PartFile>,
    /// Its run-report entry, with the part files as its outputs.
    pub entry: serde_json::Value,
    /// A tile unit: which tile, its part file and its report line (absent for a job unit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tile: Option<TilePart>,
}

/// What a tile unit's partial report records about the tile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TilePart {
    /// Its index among the job's tiles.
    pub index: usize,
    /// Its cell.
    pub cell: Cell,
    /// The job's tiles.
    pub tiles: usize,
    /// Its part file (absent when it failed).
    pub part: Option<PathBuf>,
    /// The part file's size in bytes.
    pub bytes: u64,
    /// FNV-1a 64 of the part file, hexadecimal.
    pub hash: String,
    /// Its run-report line: points (interior, halo), time, memory (absent when it failed).
    pub report: Option<TileReport>,
}

/// FNV-1a 64 of a file's bytes, and its size.
fn hash_file(path: &Path) -> std::io::Result<(u64, String)> {
    copy_hashed(&mut std::fs::File::open(path)?, &mut std::io::sink())
}

/// Copies `source` to `sink`: the size of what it copied and its FNV-1a 64 hash.
fn copy_hashed(source: &mut impl Read, sink: &mut impl Write) -> std::io::Result<(u64, String)> {
    let mut hash = Fnv1a::default();
    let mut buffer = vec![0u8; 1 << 20];
    let mut bytes = 0u64;
    loop {
        let n = source.read(&mut buffer)?;
        if n == 0 {
            break;
        }
        hash.write(&buffer[..n]);
        sink.write_all(&buffer[..n])?;
        bytes += n as u64;
    }
    Ok((bytes, format!("{:016x}", hash.0)))
}

/// Writes the partial report of the unit `spec` after its run in shard `shard` (atomically,
/// after its part files are in place): its fingerprint, each part's size and hash (a
/// succeeded unit), and `entry`. Returns the report's path.
pub fn write_part_report(
    spec: &JobSpec,
    shard: Shard,
    fingerprint: &str,
    entry: &JobEntry,
) -> Result<PathBuf, ShardError> {
    let path = part_report_path(spec);
    let mut parts = Vec::new();
    if entry.status == JobStatus::Succeeded {
        for output in job::output_paths(spec) {
            let part = part_path(&output);
            let (bytes, hash) = hash_file(&part).map_err(|source| ShardError::Io {
                path: part.clone(),
                what: "cannot read the part file just written",
                source,
            })?;
            parts.push(PartFile {
                output,
                part,
                bytes,
                hash,
            });
        }
    }
    let report = PartReport {
        format: PART_FORMAT.to_string(),
        version: env!("CARGO_PKG_VERSION").to_string(),
        job: spec.name.clone(),
        fingerprint: fingerprint.to_string(),
        shard: shard.to_string(),
        status: entry.status.as_str().to_string(),
        parts,
        entry: serde_json::to_value(entry).map_err(|e| ShardError::Io {
            path: path.clone(),
            what: "cannot encode the partial report",
            source: std::io::Error::other(e),
        })?,
        tile: None,
    };
    save_report(&path, &report)?;
    Ok(path)
}

/// Writes a partial report atomically (creating its folder).
fn save_report(path: &Path, report: &PartReport) -> Result<(), ShardError> {
    let io = |what, source| ShardError::Io {
        path: path.to_path_buf(),
        what,
        source,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| io("cannot create the folder", e))?;
    }
    atomic::write_atomically(path, |w| {
        serde_json::to_writer_pretty(&mut *w, report).map_err(std::io::Error::other)?;
        w.write_all(b"\n")
    })
    .map_err(|e| io("cannot write the partial report", e))
}

/// Writes the partial report of one tile unit of `spec`: succeeded with its part file
/// (`part`, already in place) and report line, or failed with `error`.
fn write_tile_report(
    spec: &JobSpec,
    shard: Shard,
    fingerprint: &str,
    unit: TileUnit,
    done: Result<(&Path, TileReport), &str>,
) -> Result<PathBuf, ShardError> {
    let path = tile_report_path(spec, unit.cell);
    let mut tile = TilePart {
        index: unit.index,
        cell: unit.cell,
        tiles: unit.tiles,
        part: None,
        bytes: 0,
        hash: String::new(),
        report: None,
    };
    let entry = match done {
        Ok((part, line)) => {
            let (bytes, hash) = hash_file(part).map_err(|source| ShardError::Io {
                path: part.to_path_buf(),
                what: "cannot read the part file just written",
                source,
            })?;
            let entry = JobEntry {
                seconds: line.seconds,
                fingerprint: Some(fingerprint.to_string()),
                outputs: OutputFile::of(part).into_iter().collect(),
                ..JobEntry::new(&spec.name, JobStatus::Succeeded)
            };
            tile.part = Some(part.to_path_buf());
            tile.bytes = bytes;
            tile.hash = hash;
            tile.report = Some(line);
            entry
        }
        Err(error) => JobEntry {
            error: Some(error.to_string()),
            fingerprint: Some(fingerprint.to_string()),
            ..JobEntry::new(&spec.name, JobStatus::Failed)
        },
    };
    let report = PartReport {
        format: PART_FORMAT.to_string(),
        version: env!("CARGO_PKG_VERSION").to_string(),
        job: spec.name.clone(),
        fingerprint: fingerprint.to_string(),
        shard: shard.to_string(),
        status: entry.status.as_str().to_string(),
        parts: Vec::new(),
        entry: serde_json::to_value(&entry).map_err(|e| ShardError::Io {
            path: path.clone(),
            what: "cannot encode the partial report",
            source: std::io::Error::other(e),
        })?,
        tile: Some(tile),
    };
    save_report(&path, &report)?;
    Ok(path)
}

/// Runs the tile units `units` (of one tiled job `spec`, all listed by [`units`]) in shard
/// `shard`: the job's planning pass (the whole job's, as every process of the run makes
/// it), then each tile, whose results go to its part file ([`tile_part_path`]) and whose
/// partial report ([`tile_report_path`]) is written as soon as it has finished. When the
/// job fails, every tile not yet done gets a partial report saying so (none when
/// interrupted). Returns the part files written.
pub fn run_tiles(
    spec: &JobSpec,
    shard: Shard,
    units: &[TileUnit],
    fingerprint: &str,
    options: &RunOptions<'_>,
    observer: &dyn Observer,
) -> Result<Vec<PathBuf>, ShardError> {
    let mut done = 0;
    let mut parts = Vec::new();
    let result = run_tiles_inner(
        spec,
        shard,
        units,
        fingerprint,
        options,
        observer,
        &mut done,
        &mut parts,
    );
    if let Err(e) = &result {
        let interrupted = matches!(e, ShardError::Job { source, .. } if matches!(**source, JobError::Interrupted));
        if !interrupted {
            let msg = e.to_string();
            for &u in &units[done..] {
                write_tile_report(spec, shard, fingerprint, u, Err(&msg))?;
            }
        }
    }
    result.map(|()| parts)
}

#[allow(clippy::too_many_arguments)]
fn run_tiles_inner(
    spec: &JobSpec,
    shard: Shard,
    units: &[TileUnit],
    fingerprint: &str,
    options: &RunOptions<'_>,
    observer: &dyn Observer,
    done: &mut usize,
    parts: &mut Vec<PathBuf>,
) -> Result<(), ShardError> {
    let job_error = |e: JobError| ShardError::Job {
        job: spec.name.clone(),
        source: Box::new(e),
    };
    let Some(t) = spec.tiles else {
        return Ok(());
    };
    let prepared = job::prepare(spec, options, observer).map_err(job_error)?;
    let mut tiled = TiledJob::plan(prepared, spec, t.size, options, observer).map_err(job_error)?;
    check_layout(spec, &tiled, units)?;
    for &u in units {
        let (line, result) = tiled
            .run_tile(u.index, options, observer)
            .map_err(job_error)?;
        let part = tile_part_path(spec, u.cell);
        let io = |what, source| ShardError::Io {
            path: part.clone(),
            what,
            source,
        };
        if let Some(dir) = part.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| io("cannot create the folder", e))?;
        }
        atomic::write_atomically(&part, |w| tiles::write_result(w, &result))
            .map_err(|e| io("cannot write the tile's part file", e))?;
        write_tile_report(spec, shard, fingerprint, u, Ok((&part, line)))?;
        parts.push(part);
        *done += 1;
    }
    Ok(())
}

/// Checks that the planning pass cut the tiles the units were listed with.
fn check_layout(spec: &JobSpec, tiled: &TiledJob, units: &[TileUnit]) -> Result<(), ShardError> {
    let cells = &tiled.layout().cells;
    let listed = units.first().map_or(cells.len(), |u| u.tiles);
    if cells.len() != listed || units.iter().any(|u| cells.get(u.index) != Some(&u.cell)) {
        return Err(ShardError::TilesChanged {
            job: spec.name.clone(),
            found: cells.len(),
            listed,
        });
    }
    Ok(())
}

/// Why one unit cannot be merged.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnitProblem {
    /// The unit's index.
    pub unit: usize,
    /// Its job.
    pub job: String,
    /// A tile unit's cell.
    pub tile: Option<Cell>,
    /// What is wrong (naming the file).
    pub why: String,
}

impl fmt::Display for UnitProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.tile {
            None => write!(f, "unit {} (job '{}'): {}", self.unit, self.job, self.why),
            Some(c) => write!(
                f,
                "unit {} (job '{}', tile [{}, {}, {}]): {}",
                self.unit, self.job, c[0], c[1], c[2], self.why
            ),
        }
    }
}

/// A unit whose partial results are complete and current.
#[derive(Debug, Clone)]
pub struct ReadyUnit {
    /// The unit.
    pub unit: Unit,
    /// Its partial report.
    pub report: PartReport,
}

/// Checks every unit of a run over `jobs` (as [`units`] enumerates them): each must have a
/// partial report with the fingerprint the job has now (`ascii`: the `--ascii` flag, as
/// for [`job::fingerprint`]), a succeeded status, and every output's part file (a tile's:
/// its result file) present with the recorded size and hash. Reads the part files;
/// writes nothing.
///
/// # Errors
///
/// [`ShardError::Incomplete`] listing every unit that is missing or unusable;
/// [`ShardError::Layout`] when a tiled job's tiles cannot be listed.
pub fn plan_merge(jobs: &[JobSpec], ascii: bool) -> Result<Vec<ReadyUnit>, ShardError> {
    let all = units(jobs)?;
    let mut ready = Vec::new();
    let mut problems = Vec::new();
    for unit in &all {
        let spec = &jobs[unit.job];
        let checked = match unit.tile {
            None => check_unit(spec, ascii),
            Some(t) => check_tile(spec, t, ascii),
        };
        match checked {
            Ok(report) => ready.push(ReadyUnit {
                unit: *unit,
                report,
            }),
            Err(why) => problems.push(UnitProblem {
                unit: unit.index,
                job: spec.name.clone(),
                tile: unit.tile.map(|t| t.cell),
                why,
            }),
        }
    }
    if problems.is_empty() {
        Ok(ready)
    } else {
        Err(ShardError::Incomplete {
            problems,
            units: all.len(),
        })
    }
}

/// The partial report at `path` if it is one, for `spec`'s job, succeeded and current;
/// else why not.
fn read_current(path: &Path, spec: &JobSpec, ascii: bool) -> Result<PartReport, String> {
    let text = match std::fs::read(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(format!("no partial report ({} is missing)", path.display()))
        }
        Err(e) => return Err(format!("{}: cannot read: {e}", path.display())),
    };
    let report: PartReport = serde_json::from_slice(&text)
        .map_err(|e| format!("{}: not a partial report: {e}", path.display()))?;
    if report.format != PART_FORMAT {
        return Err(format!(
            "{}: not a partial report of this format (format '{}', expected '{PART_FORMAT}')",
            path.display(),
            report.format
        ));
    }
    if report.job != spec.name {
        return Err(format!(
            "{}: written for job '{}', not this job",
            path.display(),
            report.job
        ));
    }
    if report.status != JobStatus::Succeeded.as_str() {
        let error = report
            .entry
            .get("error")
            .and_then(|e| e.as_str())
            .unwrap_or("no error recorded");
        return Err(format!(
            "its last shard run ({}) {}: {error}",
            report.shard, report.status
        ));
    }
    if report.fingerprint != job::fingerprint(spec, ascii) {
        return Err(format!(
            "{}: made from a different config, parameters, input files, --ascii or beltrami version than the job has now",
            path.display()
        ));
    }
    Ok(report)
}

/// The partial report of the tile `tile` of `spec` if it is complete and current; else
/// why not.
fn check_tile(spec: &JobSpec, tile: TileUnit, ascii: bool) -> Result<PartReport, String> {
    let path = tile_report_path(spec, tile.cell);
    let report = read_current(&path, spec, ascii)?;
    let Some(t) = &report.tile else {
        return Err(format!("{}: not a tile's partial report", path.display()));
    };
    if t.cell != tile.cell || t.index != tile.index || t.tiles != tile.tiles {
        return Err(format!(
            "{}: records tile {} of {} (cell {:?}), not tile {} of {} as the job is cut now",
            path.display(),
            t.index,
            t.tiles,
            t.cell,
            tile.index,
            tile.tiles
        ));
    }
    let Some(part) = &t.part else {
        return Err(format!("{}: records no part file", path.display()));
    };
    match hash_file(part) {
        Ok((bytes, hash)) if bytes == t.bytes && hash == t.hash => Ok(report),
        Ok(_) => Err(format!(
            "{}: differs from the part its partial report records (rewritten since?)",
            part.display()
        )),
        Err(e) => Err(format!("{}: part file missing: {e}", part.display())),
    }
}

/// The partial report of `spec` if it is complete and current; else why not.
fn check_unit(spec: &JobSpec, ascii: bool) -> Result<PartReport, String> {
    let path = part_report_path(spec);
    let report = read_current(&path, spec, ascii)?;
    if report.tile.is_some() {
        return Err(format!(
            "{}: a tile's partial report, not a whole job's",
            path.display()
        ));
    }
    let wanted = job::output_paths(spec);
    let mut recorded: Vec<&Path> = report.parts.iter().map(|p| p.output.as_path()).collect();
    let mut sorted: Vec<&Path> = wanted.iter().map(|p| p.as_path()).collect();
    recorded.sort();
    sorted.sort();
    if recorded != sorted {
        return Err(format!(
            "{}: records other outputs than the job has now",
            path.display()
        ));
    }
    for p in &report.parts {
        match hash_file(&p.part) {
            Ok((bytes, hash)) if bytes == p.bytes && hash == p.hash => {}
            Ok(_) => {
                return Err(format!(
                    "{}: differs from the part its partial report records (rewritten since?)",
                    p.part.display()
                ))
            }
            Err(e) => return Err(format!("{}: part file missing: {e}", p.part.display())),
        }
    }
    Ok(report)
}

/// Makes the final outputs of `jobs` (as given to [`plan_merge`]) from the units
/// `ready` it returned: a job unit's part files are copied to their outputs; a tiled job's
/// tile results are read (checked against their recorded hashes), its planning pass is
/// made again and its outputs written from them by the writers of an untiled run
/// ([`TiledJob::write`]). Every output is staged first (beside it) and all are renamed
/// into place only when all are complete. Returns the final run-report entries, one per
/// job in job order: a job unit's entry with its outputs (and its report's `outputs`)
/// naming the final files; a tiled job's entry with its report (and its per-tile lines).
/// `ascii`: as for [`plan_merge`].
pub fn commit_merge(
    jobs: &[JobSpec],
    ready: &[ReadyUnit],
    ascii: bool,
) -> Result<Vec<serde_json::Value>, ShardError> {
    enum Merged<'a> {
        Copied(&'a ReadyUnit),
        Tiled(Box<JobEntry>),
    }
    let mut staged = Vec::new();
    let mut merged = Vec::new();
    for (j, spec) in jobs.iter().enumerate() {
        let mine: Vec<&ReadyUnit> = ready.iter().filter(|r| r.unit.job == j).collect();
        if spec.tiles.is_some() {
            let (entry, files) = assemble_tiled(spec, &mine, ascii)?;
            staged.extend(files);
            merged.push(Merged::Tiled(Box::new(entry)));
        } else {
            for r in mine {
                for p in &r.report.parts {
                    staged.push(stage_copy(p)?);
                }
                merged.push(Merged::Copied(r));
            }
        }
    }
    for file in staged {
        let path = file.destination().to_path_buf();
        file.commit().map_err(|source| ShardError::Io {
            path,
            what: "cannot rename the merged output into place",
            source,
        })?;
    }
    let mut entries = Vec::new();
    for m in merged {
        let r = match m {
            Merged::Copied(r) => r,
            Merged::Tiled(mut entry) => {
                let paths = entry
                    .report
                    .as_ref()
                    .map(|r| r.outputs.clone())
                    .unwrap_or_default();
                for p in paths {
                    entry
                        .outputs
                        .push(OutputFile::of(&p).map_err(|source| ShardError::Io {
                            path: p.clone(),
                            what: "cannot read the merged output",
                            source,
                        })?);
                }
                entries.push(serde_json::to_value(&entry).map_err(|e| ShardError::Io {
                    path: PathBuf::from(&entry.name),
                    what: "cannot encode the job's report entry",
                    source: std::io::Error::other(e),
                })?);
                continue;
            }
        };
        let mut entry = r.report.entry.clone();
        let mut outputs = Vec::new();
        for p in &r.report.parts {
            let bytes = std::fs::metadata(&p.output)
                .map_err(|source| ShardError::Io {
                    path: p.output.clone(),
                    what: "cannot read the merged output",
                    source,
                })?
                .len();
            outputs.push(serde_json::json!({ "path": p.output, "bytes": bytes }));
        }
        if let Some(map) = entry.as_object_mut() {
            map.insert("outputs".into(), serde_json::Value::Array(outputs));
            if let Some(report) = map.get_mut("report").and_then(|r| r.as_object_mut()) {
                if let Some(listed) = report.get_mut("outputs").and_then(|o| o.as_array_mut()) {
                    for o in listed.iter_mut() {
                        if let Some(p) =
                            r.report.parts.iter().find(|p| {
                                o.as_str().is_some_and(|s| Path::new(s) == p.part.as_path())
                            })
                        {
                            *o = serde_json::json!(p.output);
                        }
                    }
                }
            }
        }
        entries.push(entry);
    }
    Ok(entries)
}

/// Stages the outputs of the tiled job `spec` from its tile units `units` (all of them,
/// in tile order): its entry for the run report (outputs not yet filled) and the staged
/// files.
fn assemble_tiled(
    spec: &JobSpec,
    units: &[&ReadyUnit],
    ascii: bool,
) -> Result<(JobEntry, Vec<atomic::Staged>), ShardError> {
    let clock = std::time::Instant::now();
    let job_error = |e: JobError| ShardError::Job {
        job: spec.name.clone(),
        source: Box::new(e),
    };
    let mut results: Vec<TileResult> = Vec::with_capacity(units.len());
    let mut lines = Vec::with_capacity(units.len());
    let mut listed = Vec::with_capacity(units.len());
    let mut seconds = 0.0;
    for r in units {
        let (Some(unit), Some(t)) = (r.unit.tile, &r.report.tile) else {
            continue;
        };
        let Some(part) = &t.part else { continue };
        let io = |what, source| ShardError::Io {
            path: part.clone(),
            what,
            source,
        };
        // Hashed as `hash_file` hashes it (the hash is of its 1 MiB reads).
        let mut data = Vec::new();
        let (bytes, hash) = std::fs::File::open(part)
            .and_then(|mut f| copy_hashed(&mut f, &mut data))
            .map_err(|e| io("cannot read the tile's part file", e))?;
        if bytes != t.bytes || hash != t.hash {
            return Err(io(
                "changed while the merge read it",
                std::io::Error::other("its size or hash is not the one its partial report records"),
            ));
        }
        let result =
            tiles::read_result(&mut data.as_slice()).map_err(|source| ShardError::TileFormat {
                path: part.clone(),
                source,
            })?;
        results.push(result);
        lines.extend(t.report.clone());
        listed.push(unit);
        seconds += r
            .report
            .entry
            .get("seconds")
            .and_then(|s| s.as_f64())
            .unwrap_or(0.0);
    }
    let options = RunOptions {
        ascii,
        ..RunOptions::default()
    };
    let size = spec.tiles.map_or(1.0, |t| t.size);
    let prepared = job::prepare(spec, &options, &Silent).map_err(job_error)?;
    let tiled = TiledJob::plan(prepared, spec, size, &options, &Silent).map_err(job_error)?;
    check_layout(spec, &tiled, &listed)?;
    if listed.len() != tiled.layout().len() {
        return Err(ShardError::TilesChanged {
            job: spec.name.clone(),
            found: tiled.layout().len(),
            listed: listed.len(),
        });
    }
    let (report, files) = tiled
        .write(spec, &options, &results, lines, &Silent)
        .map_err(job_error)?;
    let entry = JobEntry {
        seconds: seconds + clock.elapsed().as_secs_f64(),
        fingerprint: Some(job::fingerprint(spec, ascii)),
        report: Some(report),
        ..JobEntry::new(&spec.name, JobStatus::Succeeded)
    };
    Ok((entry, files))
}

/// Stages a copy of one part file at its output, failing if its bytes are not the
/// recorded ones.
fn stage_copy(p: &PartFile) -> Result<atomic::Staged, ShardError> {
    let io = |path: &Path, what, source| ShardError::Io {
        path: path.to_path_buf(),
        what,
        source,
    };
    let mut source =
        std::fs::File::open(&p.part).map_err(|e| io(&p.part, "cannot open the part file", e))?;
    atomic::stage(&p.output, |w| {
        let (bytes, hash) = copy_hashed(&mut source, w)?;
        if bytes != p.bytes || hash != p.hash {
            return Err(std::io::Error::other(format!(
                "{} changed while it was copied",
                p.part.display()
            )));
        }
        Ok(())
    })
    .map_err(|e| io(&p.output, "cannot write the merged output", e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_and_validate() {
        assert_eq!("2/5".parse::<Shard>().unwrap(), Shard { k: 2, n: 5 });
        assert_eq!(" 1 / 1 ".parse::<Shard>().unwrap(), Shard { k: 1, n: 1 });
        for (text, fragment) in [
            ("0/3", "K counts from 1"),
            ("4/3", "must not exceed N"),
            ("1/0", "at least 1"),
            ("a/b", "expected K/N"),
            ("3", "expected K/N"),
            ("-1/3", "expected K/N"),
            ("1/2/3", "expected K/N"),
            ("1.5/3", "expected K/N"),
        ] {
            let e = text.parse::<Shard>().unwrap_err().to_string();
            assert!(e.contains(fragment), "{text}: {e}");
        }
    }

    #[test]
    fn every_unit_runs_in_exactly_one_shard() {
        let units: Vec<Unit> = (0..7)
            .map(|i| Unit {
                index: i,
                job: i,
                tile: None,
            })
            .collect();
        for n in 1..=9 {
            for u in &units {
                let hits = (1..=n).filter(|&k| Shard { k, n }.selects(u)).count();
                assert_eq!(hits, 1, "unit {} with {n} shards", u.index);
            }
        }
    }

    #[test]
    fn parts_live_beside_their_outputs() {
        assert_eq!(
            part_path(Path::new("/o/a/denoised.ply")),
            PathBuf::from("/o/a/.beltrami-parts/denoised.ply")
        );
    }
}
