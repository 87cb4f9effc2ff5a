//! Resource limits: a memory estimate per job before it runs, the memory available to
//! the process, and `--max-memory` sizes.
//!
//! The estimate is a pure function of the job's point counts and parameters, made before
//! the neighbour search, so the neighbour lists (the largest part) are only known within
//! bounds: the pipeline stores, per target point and scan, `k_c` (Eq. 9) neighbour indices
//! where the scan overlaps the point and fewer or none where it does not (`u32`, in CSR
//! form with one `u64` start per point and one `u16` count per point and scan,
//! `neighborhood::NeighborLists`), so
//! `Σ_c min(k_max, points in scan c)` entries per target point at most, and about
//! `k_min` (the point's own scan; the others may not overlap) at the least; with
//! `neighbors.thin_parts` a second list of `4 k_c` per scan (within 2R, at most 64) comes on top. The
//! peak is the largest of
//! three phases: the neighbour search (the per-chunk lists and their concatenation exist
//! together), the iterations, and the writing (see `docs/hardening.md`).

use serde::Serialize;

use crate::params::{Interpolation, Params, ThinParts, Triangulation, Twicing};

/// Bytes per point of every scan: the file's positions (f64) and the posed copy the
/// pipeline reads (f64).
pub const INPUT_BYTES_PER_POINT: u64 = 24 + 24;
/// Bytes per point of every scan in the neighbour search: the k-d tree (coordinates,
/// item index and leaf bookkeeping, about 40 bytes), the pipeline's concatenated
/// positions (24) and every point's last normal for the crease test (24).
pub const SEARCH_BYTES_PER_POINT: u64 = 40 + 24 + 24;
/// Bytes per target point of the flow's per-point state: point ids (8), initial
/// positions (24), normals (24), planarity (8), and the per-iteration results (72), once
/// in the per-chunk vectors and once collected.
pub const FLOW_BYTES_PER_TARGET: u64 = 8 + 24 + 24 + 8 + 2 * 72;
/// Bytes per target point of the result: positions (24), normals (24), stability flag (1).
pub const OUTCOME_BYTES_PER_TARGET: u64 = 24 + 24 + 1;
/// Bytes per point of the largest output being built: positions (24), float normals
/// (12), `normal_unstable` (1), `scan_index` (2), and the flattened world-frame positions
/// and normals it is built from (48); plus the carried vertex properties.
pub const OUTPUT_BYTES_PER_POINT: u64 = 24 + 12 + 1 + 2 + 48;
/// Bytes per point of every scan's own triangulation (`grid.triangulation: scan`): about
/// two triangles of three `u32` (24), a `u32` start (4), six incident-triangle `u32`s
/// (24) and the `u32` of its coincident copies' first (4).
pub const MESH_BYTES_PER_POINT: u64 = 24 + 4 + 24 + 4;
/// Bytes per point of the largest scan while its triangulation is built (spade's
/// half-edge structure and the image coordinates), on top of the meshes already made.
pub const MESH_BUILD_BYTES_PER_POINT: u64 = 256;
/// Bytes per target point of `flow.twicing` (`flow::twicing`) besides its stored
/// neighbours: the tree over the results (40) and their copy (24), the cells over them
/// (`flow::nearest`: 4 per point and about 1 for the cell map), the flow's start positions
/// (24), and the per-stage residuals, local means and moves (56).
pub const TWICING_BYTES_PER_TARGET: u64 = 40 + 24 + 5 + 24 + 56;
/// Bytes per target point that twicing's swept lists add (above `flow::twicing::LARGE`
/// points): the points in x order and each point's slab (4 + 4).
pub const TWICING_SWEPT_BYTES_PER_TARGET: u64 = 4 + 4;
/// Slabs whose lists twicing's sweep holds at once, at most (an estimate: a slab waits for
/// the slabs its lists reach; 16 × 16,384 points is a band of 262,144 points across x).
pub const TWICING_SWEPT_SLABS: u64 = 16;
/// Bytes per neighbour-list entry (a `u32` point index).
pub const BYTES_PER_ENTRY: u64 = 4;
/// Bytes per target point of neighbour-list bookkeeping besides the counts (a `u64` start).
pub const BYTES_PER_LIST_START: u64 = 8;
/// Bytes per target point and scan of neighbour-list bookkeeping (a `u16` count).
pub const BYTES_PER_LIST_COUNT: u64 = 2;
/// How many copies of the neighbour lists exist at the peak (per-chunk lists and their
/// concatenation).
pub const LIST_COPIES: u64 = 2;

/// What the estimate needs to know about one scan of a job.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScanCounts {
    /// Points used (after dropping non-finite ones).
    pub points: usize,
    /// Bytes per point of the other vertex properties carried to the outputs.
    pub property_bytes: usize,
    /// Whether the scan is denoised (a target).
    pub target: bool,
}

/// The memory a job is expected to need at its peak, in bytes, by part.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct MemoryEstimate {
    /// Upper bound of the peak: every scan gives `min(k_max, its points)` neighbours to
    /// every target point.
    pub total: u64,
    /// The peak's floor: only the point's own scan gives neighbours, `k_min` of them.
    /// About the least a job needs (points at scan borders or in sparse parts can have
    /// fewer neighbours within R, so it is not a strict lower bound).
    pub minimum: u64,
    /// Neighbour lists (one copy), at their upper bound.
    pub neighbor_lists: u64,
    /// Neighbour lists (one copy), at the floor.
    pub neighbor_lists_min: u64,
    /// Upper bound on neighbour-list entries per target point (all scans together).
    pub max_entries_per_point: u64,
    /// Neighbour-list entries per target point at the floor (`k_min`).
    pub min_entries_per_point: u64,
    /// The scans as read and posed, with their vertex properties.
    pub inputs: u64,
    /// k-d trees and the pipeline's copy of the positions.
    pub search: u64,
    /// Per-target-point state of the flow.
    pub flow: u64,
    /// The result: positions, normals, flags of the target points.
    pub outcome: u64,
    /// The largest output cloud while it is built.
    pub output: u64,
    /// `flow.twicing` after the flow (counted unless it is `off`: an upper bound, since
    /// `auto` decides on the measured disagreement).
    pub twicing: u64,
    /// The scans' own triangulations (`grid.triangulation` other than `point` with
    /// `linear` interpolation; counted for a single cloud too: an upper bound), and the
    /// largest scan's while it is built.
    pub meshes: u64,
}

/// The memory one tile of a tiled job adds to the planning pass's, bytes (an upper bound):
/// its neighbour lists over its `rows` target points (interior and halo, `entries_per_row`
/// entries each at most, [`MemoryEstimate::max_entries_per_point`], with the bookkeeping
/// of `scans` counts, [`LIST_COPIES`] of them while they are built), the flow's state of
/// those rows, and its own copy of the job's `all_points` positions.
pub fn tile_bytes(rows: u64, entries_per_row: u64, scans: u64, all_points: u64) -> u64 {
    let per_row = entries_per_row
        .saturating_mul(BYTES_PER_ENTRY)
        .saturating_add(BYTES_PER_LIST_START)
        .saturating_add(scans.saturating_mul(BYTES_PER_LIST_COUNT))
        .saturating_mul(LIST_COPIES)
        .saturating_add(FLOW_BYTES_PER_TARGET)
        .saturating_add(OUTCOME_BYTES_PER_TARGET);
    rows.saturating_mul(per_row)
        .saturating_add(all_points.saturating_mul(24))
}

/// The process's peak resident set size so far (Linux `VmHWM` of `/proc/self/status`),
/// bytes; `None` elsewhere.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Estimates the peak memory of denoising `scans` with `params`.
///
/// Saturates instead of overflowing, so absurd counts give `u64::MAX`, never a panic.
pub fn estimate(scans: &[ScanCounts], params: &Params, merged: bool) -> MemoryEstimate {
    let k_max = params.neighbors.k_max as u64;
    let n_scans = scans.len() as u64;
    let mut all_points = 0u64;
    let mut targets = 0u64;
    let mut inputs = 0u64;
    let mut max_entries_per_point = 0u64;
    let mut merged_props = 0u64;
    let mut largest_scan_output = 0u64;
    let mut largest_scan = 0u64;
    for s in scans {
        let n = s.points as u64;
        all_points = all_points.saturating_add(n);
        largest_scan = largest_scan.max(n);
        inputs = inputs.saturating_add(
            n.saturating_mul(INPUT_BYTES_PER_POINT.saturating_add(s.property_bytes as u64)),
        );
        max_entries_per_point = max_entries_per_point.saturating_add(k_max.min(n));
        if s.target {
            targets = targets.saturating_add(n);
            merged_props = merged_props.saturating_add(n.saturating_mul(s.property_bytes as u64));
            largest_scan_output = largest_scan_output.max(
                n.saturating_mul(OUTPUT_BYTES_PER_POINT.saturating_add(s.property_bytes as u64)),
            );
        }
    }
    let mut min_entries_per_point = if targets > 0 {
        params.neighbors.k_min as u64
    } else {
        0
    };
    // `neighbors.thin_parts`: a second list of up to 4 k_c (at most 64) per scan within 2R
    // (`flow::setup::WIDE_AT_MOST`), for a single
    // cloud under `auto` (counted whether or not it turns out unstructured: an upper bound).
    let wide = match params.neighbors.thin_parts {
        ThinParts::Separate => true,
        ThinParts::Off => false,
        ThinParts::Auto => scans.len() == 1,
    };
    if wide && targets > 0 {
        for s in scans {
            max_entries_per_point =
                max_entries_per_point.saturating_add((4 * k_max).min(64).min(s.points as u64));
        }
        min_entries_per_point =
            min_entries_per_point.saturating_add((4 * params.neighbors.k_min as u64).min(64));
    }
    let bookkeeping = targets.saturating_mul(
        BYTES_PER_LIST_START.saturating_add(n_scans.saturating_mul(BYTES_PER_LIST_COUNT)),
    );
    let lists = |per_point: u64| {
        targets
            .saturating_mul(per_point)
            .saturating_mul(BYTES_PER_ENTRY)
            .saturating_add(bookkeeping)
    };
    let neighbor_lists = lists(max_entries_per_point);
    let neighbor_lists_min = lists(min_entries_per_point);
    let search = all_points.saturating_mul(SEARCH_BYTES_PER_POINT);
    let meshes = if params.grid.interpolation == Interpolation::Linear
        && params.grid.triangulation != Triangulation::Point
    {
        all_points
            .saturating_mul(MESH_BYTES_PER_POINT)
            .saturating_add(largest_scan.saturating_mul(MESH_BUILD_BYTES_PER_POINT))
    } else {
        0
    };
    let flow = targets.saturating_mul(FLOW_BYTES_PER_TARGET);
    let twicing = if params.flow.twicing == Twicing::Off || params.flow.iterations == 0 {
        0
    } else {
        use crate::flow::twicing::{self, Lists};
        let points = targets.min(usize::MAX as u64) as usize;
        let ties = twicing::TIES as u64;
        match Lists::for_points(points) {
            Lists::Stored => {
                let width = twicing::stored(points) as u64 + ties;
                targets.saturating_mul(TWICING_BYTES_PER_TARGET.saturating_add(4 * width))
            }
            Lists::Swept { slab } => {
                // The widest stage's lists (a `Vec` each) for the slabs in flight.
                let widest = twicing::STAGES
                    .iter()
                    .map(|s| s.k.max(s.k2))
                    .max()
                    .unwrap_or(0) as u64;
                let per_list = 4 * (widest + ties) + 24;
                targets
                    .saturating_mul(TWICING_BYTES_PER_TARGET + TWICING_SWEPT_BYTES_PER_TARGET)
                    .saturating_add(TWICING_SWEPT_SLABS * slab as u64 * per_list)
            }
        }
    };
    let outcome = targets.saturating_mul(OUTCOME_BYTES_PER_TARGET);
    let output = if merged {
        targets
            .saturating_mul(OUTPUT_BYTES_PER_POINT)
            .saturating_add(merged_props)
            .max(largest_scan_output)
    } else {
        largest_scan_output
    };
    let sum = |parts: &[u64]| parts.iter().fold(0u64, |a, &b| a.saturating_add(b));
    let peak = |lists: u64| {
        let searching = sum(&[inputs, search, LIST_COPIES.saturating_mul(lists)]);
        let iterating = sum(&[inputs, search, lists, meshes, flow, outcome]);
        // The flow's lists and meshes are dropped before it.
        let twicing = sum(&[inputs, search, flow, outcome, twicing]);
        let writing = sum(&[inputs, outcome, output]);
        searching.max(iterating).max(twicing).max(writing)
    };
    MemoryEstimate {
        total: peak(neighbor_lists),
        minimum: peak(neighbor_lists_min),
        neighbor_lists,
        neighbor_lists_min,
        max_entries_per_point,
        min_entries_per_point,
        inputs,
        search,
        flow,
        outcome,
        output,
        meshes,
        twicing,
    }
}

/// Where a memory budget comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BudgetSource {
    /// `--max-memory`.
    MaxMemory,
    /// `MemAvailable` of `/proc/meminfo`.
    MemAvailable,
    /// The cgroup's `memory.max` less its `memory.current` (a container limit).
    Cgroup,
}

impl std::fmt::Display for BudgetSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            BudgetSource::MaxMemory => "the --max-memory budget",
            BudgetSource::MemAvailable => "the available memory (MemAvailable)",
            BudgetSource::Cgroup => "the memory left under the cgroup limit",
        })
    }
}

/// A memory budget in bytes and where it comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Budget {
    /// Bytes.
    pub bytes: u64,
    /// Its origin.
    pub source: BudgetSource,
}

/// The bytes of `estimate` compared with `budget`: with `--max-memory` the upper bound
/// (the whole job must fit); against the memory available now the floor less the scans
/// already read (which the available memory no longer counts), so only a job that
/// cannot fit even at the least is refused.
pub fn needed(estimate: &MemoryEstimate, budget: &Budget) -> u64 {
    match budget.source {
        BudgetSource::MaxMemory => estimate.total,
        BudgetSource::MemAvailable | BudgetSource::Cgroup => {
            estimate.minimum.saturating_sub(estimate.inputs)
        }
    }
}

/// `MemAvailable` from the text of `/proc/meminfo`, in bytes.
pub fn parse_meminfo(text: &str) -> Option<u64> {
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let mut fields = line["MemAvailable:".len()..].split_whitespace();
    let value: u64 = fields.next()?.parse().ok()?;
    let unit = match fields.next() {
        Some("kB") | Some("KB") | Some("kb") => 1024,
        None => 1,
        Some(_) => return None,
    };
    value.checked_mul(unit)
}

/// The memory left under a cgroup v2 limit, from `memory.max` and `memory.current`;
/// `None` when there is no limit (`max`) or the files do not parse.
pub fn parse_cgroup(max: &str, current: &str) -> Option<u64> {
    let max: u64 = max.trim().parse().ok()?;
    let current: u64 = current.trim().parse().ok()?;
    Some(max.saturating_sub(current))
}

/// The memory this process can use now: the smaller of `MemAvailable` and what the
/// process's cgroup (v2) still allows; `None` where neither can be read (not Linux).
pub fn available_memory() -> Option<Budget> {
    let mem = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|t| parse_meminfo(&t))
        .map(|bytes| Budget {
            bytes,
            source: BudgetSource::MemAvailable,
        });
    let cgroup = cgroup_dir().and_then(|dir| {
        let max = std::fs::read_to_string(dir.join("memory.max")).ok()?;
        let current = std::fs::read_to_string(dir.join("memory.current")).ok()?;
        parse_cgroup(&max, &current).map(|bytes| Budget {
            bytes,
            source: BudgetSource::Cgroup,
        })
    });
    match (mem, cgroup) {
        (Some(a), Some(b)) => Some(if b.bytes < a.bytes { b } else { a }),
        (a, b) => a.or(b),
    }
}

/// The process's cgroup v2 folder (`0::/path` in `/proc/self/cgroup`).
fn cgroup_dir() -> Option<std::path::PathBuf> {
    let text = std::fs::read_to_string("/proc/self/cgroup").ok()?;
    let rel = text.lines().find_map(|l| l.strip_prefix("0::"))?;
    Some(std::path::Path::new("/sys/fs/cgroup").join(rel.trim_start_matches('/')))
}

/// Why a `--max-memory` value was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("expected a size such as 500M, 8G or 1.5T (K, M, G, T are powers of 1024; a plain number is bytes), got '{0}'")]
pub struct SizeError(pub String);

/// Parses a size: a non-negative number with an optional suffix `K`, `M`, `G`, `T`
/// (powers of 1024; `KB`, `KiB`, lower case and a final `B` are accepted too).
pub fn parse_size(text: &str) -> Result<u64, SizeError> {
    let err = || SizeError(text.to_string());
    let t = text.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (number, unit) = t.split_at(split);
    let unit = unit.trim().to_ascii_uppercase();
    let unit = unit
        .strip_suffix("IB")
        .or_else(|| unit.strip_suffix('B'))
        .unwrap_or(&unit);
    let scale: u64 = match unit {
        "" => 1,
        "K" => 1 << 10,
        "M" => 1 << 20,
        "G" => 1 << 30,
        "T" => 1 << 40,
        _ => return Err(err()),
    };
    if number.is_empty() || number.matches('.').count() > 1 {
        return Err(err());
    }
    let value: f64 = number.parse().map_err(|_| err())?;
    let bytes = value * scale as f64;
    if !bytes.is_finite() || bytes < 1.0 || bytes >= u64::MAX as f64 {
        return Err(err());
    }
    Ok(bytes.round() as u64)
}

/// A byte count for people: `1.50 GiB`, `512.0 MiB`, `900 B`.
pub fn human(bytes: u64) -> String {
    const UNITS: [&str; 5] = ["KiB", "MiB", "GiB", "TiB", "PiB"];
    if bytes < 1024 {
        return format!("{bytes} B");
    }
    let mut v = bytes as f64 / 1024.0;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    format!("{v:.2} {}", UNITS[u])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The defaults with `k_max`, without twicing (its phase is tested on its own).
    fn params(k_max: usize) -> Params {
        let mut p = Params::default();
        p.neighbors.k_max = k_max;
        p.flow.twicing = Twicing::Off;
        p
    }

    #[test]
    fn a_single_cloud_counts_the_thin_parts_list() {
        let one = [ScanCounts {
            points: 10_000,
            property_bytes: 0,
            target: true,
        }];
        let auto = estimate(&one, &params(96), true);
        // 96 within R and up to 64 within 2R; at least 16 + 64.
        assert_eq!(auto.max_entries_per_point, 96 + 64);
        assert_eq!(auto.min_entries_per_point, 80);
        let mut off = params(96);
        off.neighbors.thin_parts = ThinParts::Off;
        let e = estimate(&one, &off, true);
        assert_eq!((e.max_entries_per_point, e.min_entries_per_point), (96, 16));
        assert!(e.total < auto.total);
    }

    #[test]
    fn estimate_adds_up_the_parts() {
        let scans = [
            ScanCounts {
                points: 1000,
                property_bytes: 5,
                target: true,
            },
            ScanCounts {
                points: 50,
                property_bytes: 0,
                target: false,
            },
        ];
        let e = estimate(&scans, &params(96), true);
        // Entries: up to 96 from scan 0, all 50 from scan 1, for each of 1000 targets;
        // at least k_min = 16 from the point's own scan.
        assert_eq!(e.max_entries_per_point, 146);
        assert_eq!(e.min_entries_per_point, 16);
        // Bookkeeping: one u64 start per target point and one u16 count per point and scan.
        assert_eq!(e.neighbor_lists, 1000 * 146 * 4 + 1000 * (8 + 2 * 2));
        assert_eq!(e.neighbor_lists_min, 1000 * 16 * 4 + 1000 * (8 + 2 * 2));
        assert_eq!(e.inputs, 1000 * (48 + 5) + 50 * 48);
        // k-d tree (40), positions (24), last normals (24) per point of every scan.
        assert_eq!(e.search, 1050 * (40 + 24 + 24));
        assert_eq!(e.flow, 1000 * FLOW_BYTES_PER_TARGET);
        assert_eq!(e.outcome, 1000 * OUTCOME_BYTES_PER_TARGET);
        assert_eq!(e.output, 1000 * (OUTPUT_BYTES_PER_POINT + 5));
        // The scans' own triangulations, and the largest scan's while it is built.
        assert_eq!(e.meshes, 1050 * 56 + 1000 * 256);
        // The search phase (two copies of the lists) is the peak with the upper bound;
        // at the floor the iterations are.
        assert_eq!(e.total, e.inputs + e.search + 2 * e.neighbor_lists);
        assert_eq!(e.twicing, 0);
        assert_eq!(
            e.minimum,
            e.inputs + e.search + e.neighbor_lists_min + e.meshes + e.flow + e.outcome
        );
        assert!(e.minimum < e.total);
        // With twicing (the default): its stored neighbours (512 per point at this size),
        // after the flow's lists and meshes are dropped, set the floor and the peak here.
        let mut on = params(96);
        on.flow.twicing = Twicing::Auto;
        let t = estimate(&scans, &on, true);
        assert_eq!(t.twicing, 1000 * (TWICING_BYTES_PER_TARGET + 4 * 576));
        let twicing = t.inputs + t.search + t.flow + t.outcome + t.twicing;
        assert!(twicing > e.minimum && twicing > e.total);
        assert_eq!((t.minimum, t.total), (twicing, twicing));
        // Above `twicing::LARGE` targets its lists are swept: the slabs' in flight, not
        // every point's (10 M × 320 entries would be 12.8 GB).
        let big = [ScanCounts {
            points: 10_000_000,
            property_bytes: 0,
            target: true,
        }];
        let b = estimate(&big, &on, true);
        assert_eq!(
            b.twicing,
            10_000_000 * (TWICING_BYTES_PER_TARGET + TWICING_SWEPT_BYTES_PER_TARGET)
                + TWICING_SWEPT_SLABS * 16_384 * (4 * 576 + 24)
        );
        assert!(b.twicing < 10_000_000 * (TWICING_BYTES_PER_TARGET + 4 * 320) / 5);
        // No iterations, no twicing.
        on.flow.iterations = 0;
        assert_eq!(estimate(&scans, &on, true).twicing, 0);
        // Without a merged output the largest per-scan output counts (the same scan here).
        assert_eq!(estimate(&scans, &params(96), false).output, e.output);
        // Lower k_max, fewer entries.
        assert_eq!(
            estimate(&scans, &params(16), true).max_entries_per_point,
            32
        );
    }

    #[test]
    fn budgets_compare_the_bound_that_fits_their_meaning() {
        let scans = [ScanCounts {
            points: 10_000,
            property_bytes: 0,
            target: true,
        }];
        let e = estimate(&scans, &params(96), true);
        let explicit = Budget {
            bytes: 1,
            source: BudgetSource::MaxMemory,
        };
        let available = Budget {
            bytes: 1,
            source: BudgetSource::MemAvailable,
        };
        assert_eq!(needed(&e, &explicit), e.total);
        assert_eq!(needed(&e, &available), e.minimum - e.inputs);
        assert!(needed(&e, &available) < needed(&e, &explicit));
    }

    #[test]
    fn estimate_grows_linearly_in_points_and_saturates() {
        let one = |n| {
            estimate(
                &[ScanCounts {
                    points: n,
                    property_bytes: 0,
                    target: true,
                }],
                &params(96),
                true,
            )
            .total
        };
        assert_eq!(one(2000), 2 * one(1000));
        let huge = [ScanCounts {
            points: usize::MAX,
            property_bytes: usize::MAX,
            target: true,
        }; 3];
        assert_eq!(estimate(&huge, &params(4096), true).total, u64::MAX);
    }

    #[test]
    fn sizes_parse_in_powers_of_1024() {
        assert_eq!(parse_size("500M").unwrap(), 500 << 20);
        assert_eq!(parse_size("8G").unwrap(), 8 << 30);
        assert_eq!(parse_size("8g").unwrap(), 8 << 30);
        assert_eq!(parse_size("8GiB").unwrap(), 8 << 30);
        assert_eq!(parse_size("8 GB").unwrap(), 8 << 30);
        assert_eq!(parse_size("1.5K").unwrap(), 1536);
        assert_eq!(parse_size("4096").unwrap(), 4096);
        assert_eq!(parse_size("1T").unwrap(), 1 << 40);
        for bad in [
            "", "G", "-1G", "0", "0.2", "1.2.3M", "12X", "1e3", "inf", "nanM",
        ] {
            assert!(parse_size(bad).is_err(), "{bad}");
        }
        assert!(parse_size("12X").unwrap_err().to_string().contains("'12X'"));
    }

    #[test]
    fn meminfo_and_cgroup_parse() {
        let text = "MemTotal:       24683612 kB\nMemFree:        20040676 kB\nMemAvailable:   23568776 kB\n";
        assert_eq!(parse_meminfo(text), Some(23568776 * 1024));
        assert_eq!(parse_meminfo("MemTotal: 5 kB\n"), None);
        assert_eq!(parse_meminfo("MemAvailable: x kB\n"), None);
        assert_eq!(parse_cgroup("1000\n", "250\n"), Some(750));
        assert_eq!(parse_cgroup("max\n", "250\n"), None);
        assert_eq!(parse_cgroup("100", "250"), Some(0));
    }

    #[test]
    fn available_memory_is_positive_where_it_can_be_read() {
        if let Some(b) = available_memory() {
            assert!(b.bytes > 0, "{b:?}");
        } else {
            assert!(!cfg!(target_os = "linux") || !std::path::Path::new("/proc/meminfo").exists());
        }
    }

    #[test]
    fn human_sizes() {
        assert_eq!(human(900), "900 B");
        assert_eq!(human(1536), "1.50 KiB");
        assert_eq!(human(3 << 30), "3.00 GiB");
    }
}
