//! Tiled jobs (`tiles: { size: LENGTH }`): the job's target points cut into cubes of edge
//! `size` on a grid from the job's local origin, each cube run as its own flow over its
//! **interior** (the target points whose position as given falls in the cube) and a
//! **halo** (the other target points whose flow start position lies within the halo
//! width of the cube, [`crate::pipeline::Halo`]), with every global quantity taken from
//! one planning pass over the whole job ([`crate::pipeline::plan`]). Only the interior's
//! results are kept, so the outputs are the untiled job's, byte for byte
//! (`docs/algorithm.md`, "Tiles").
//!
//! This module holds the geometry: which tile a point belongs to ([`layout`]) and which
//! points a tile's halo takes ([`StartBuckets::tile_rows`]); and the binary format of one
//! tile's results ([`write_result`], [`read_result`]), the part file of a tile's work unit
//! in a sharded run (`docs/cluster.md`, "Tiles as work units").

use std::collections::{BTreeMap, HashMap};
use std::io::{Read, Write};

use serde::{Deserialize, Serialize};

use crate::pipeline::{Halo, IterationStats, PointState, StatSums, Status, TileResult, Updates};

/// A tile's place on the grid: `floor(p / size)` per axis.
pub type Cell = [i64; 3];

/// The cell of the position `p` (the job's local frame).
pub fn cell_of(p: &[f64; 3], size: f64) -> Cell {
    p.map(|v| (v / size).floor() as i64)
}

/// Euclidean distance from `p` to the cube of `cell` (0 inside).
pub fn box_distance(p: &[f64; 3], cell: Cell, size: f64) -> f64 {
    let mut d2 = 0.0;
    for k in 0..3 {
        let lo = cell[k] as f64 * size;
        let hi = (cell[k] + 1) as f64 * size;
        let gap = (lo - p[k]).max(p[k] - hi).max(0.0);
        d2 += gap * gap;
    }
    d2.sqrt()
}

/// The tiles of a job: per occupied cell (ascending), its interior rows (ascending).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Layout {
    /// Occupied cells, ascending.
    pub cells: Vec<Cell>,
    /// Per cell, the target rows whose position as given falls in it, ascending.
    pub interior: Vec<Vec<u32>>,
}

impl Layout {
    /// Number of tiles.
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }
}

/// Cuts the target rows at `input` (their positions as given, local frame) into tiles.
pub fn layout(input: &[[f64; 3]], size: f64) -> Layout {
    let mut map: BTreeMap<Cell, Vec<u32>> = BTreeMap::new();
    for (t, p) in input.iter().enumerate() {
        map.entry(cell_of(p, size)).or_default().push(t as u32);
    }
    let (cells, interior) = map.into_iter().unzip();
    Layout { cells, interior }
}

/// The target rows bucketed by the cell of their flow start position, to find halos
/// without visiting every point per tile.
#[derive(Debug, Clone)]
pub struct StartBuckets {
    size: f64,
    buckets: HashMap<Cell, Vec<u32>>,
}

impl StartBuckets {
    /// Buckets rows `0..rows` by `start(row)` on the grid of `size`.
    pub fn new(rows: usize, size: f64, start: impl Fn(usize) -> [f64; 3]) -> Self {
        let mut buckets: HashMap<Cell, Vec<u32>> = HashMap::new();
        for t in 0..rows {
            buckets
                .entry(cell_of(&start(t), size))
                .or_default()
                .push(t as u32);
        }
        StartBuckets { size, buckets }
    }

    /// The rows a tile runs: its `interior` and every other row whose start position lies
    /// within `width` of the tile's cube, ascending, each with whether it is interior.
    pub fn tile_rows(
        &self,
        cell: Cell,
        interior: &[u32],
        width: f64,
        start: impl Fn(usize) -> [f64; 3],
    ) -> (Vec<u32>, Vec<bool>) {
        let mut rows: Vec<u32> = interior.to_vec();
        // A bucket's points may sit a rounding outside its cube: a cell's margin more.
        let reach = width + self.size;
        for (b, members) in &self.buckets {
            let gap2: f64 = (0..3)
                .map(|k| {
                    let cells = (b[k] - cell[k]).abs() - 1;
                    let g = (cells.max(0) as f64) * self.size;
                    g * g
                })
                .sum();
            if gap2.sqrt() > reach {
                continue;
            }
            rows.extend(
                members
                    .iter()
                    .filter(|&&t| box_distance(&start(t as usize), cell, self.size) <= width),
            );
        }
        rows.sort_unstable();
        rows.dedup();
        let mut mask = vec![false; rows.len()];
        let mut k = 0;
        for (i, &t) in rows.iter().enumerate() {
            if k < interior.len() && interior[k] == t {
                mask[i] = true;
                k += 1;
            }
        }
        (rows, mask)
    }
}

/// What the run report says about one tile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TileReport {
    /// Its index among the job's tiles (ascending cells).
    pub index: usize,
    /// Its cell.
    pub cell: Cell,
    /// Interior target points (its results).
    pub interior: usize,
    /// Halo target points (run, results dropped).
    pub halo: usize,
    /// Seconds: its neighbour lists and flow.
    pub seconds: f64,
    /// Its memory estimated before it started, on top of the planning pass's
    /// ([`crate::resources::tile_bytes`]).
    pub estimated_bytes: u64,
    /// The process's peak resident memory when it had finished (Linux; monotone over a
    /// run, so a tile's own peak where a process runs one tile).
    pub peak_rss_bytes: Option<u64>,
    /// Point updates its passes (and slab step) made: each step computes only the halo
    /// rows still needed (`docs/algorithm.md`, "Tiles").
    pub point_updates: u64,
    /// The same without that taper: every row of the tile at each of those steps.
    pub point_updates_full: u64,
    /// Rows the face-normal filter's steps computed.
    pub filter_updates: u64,
    /// The same without the taper.
    pub filter_updates_full: u64,
}

/// What the run report says about a tiled job.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TilesReport {
    /// The cube edge, world units.
    pub size: f64,
    /// The halo every tile took.
    pub halo: Halo,
    /// Seconds of the planning pass (reading excluded).
    pub plan_s: f64,
    /// The tiles run, ascending.
    pub tiles: Vec<TileReport>,
}

/// The first bytes of a tile's result file: its format and version.
pub const RESULT_MAGIC: &[u8; 16] = b"beltrami-tile/2\n";

/// Why a tile's result file cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum TileFormatError {
    /// Reading failed or the file ended early.
    #[error("cannot read the tile result: {0}")]
    Io(#[from] std::io::Error),
    /// Not a tile result of this version.
    #[error("not a tile result of format '{}' (it starts with {found:?})", String::from_utf8_lossy(&RESULT_MAGIC[..15]))]
    Magic {
        /// Its first bytes.
        found: Vec<u8>,
    },
    /// A field is out of range.
    #[error("bad tile result: {what}")]
    Bad {
        /// Which field, with its value.
        what: String,
    },
}

fn status_code(s: Status) -> u8 {
    match s {
        Status::Moved => 0,
        Status::HeldNoCoverage => 1,
        Status::Degenerate => 2,
        Status::NonFinite => 3,
    }
}

fn status_of(code: u8) -> Option<Status> {
    Some(match code {
        0 => Status::Moved,
        1 => Status::HeldNoCoverage,
        2 => Status::Degenerate,
        3 => Status::NonFinite,
        _ => return None,
    })
}

/// Writes a tile's results (`docs/cluster.md` gives the layout): [`RESULT_MAGIC`]; the
/// point count and iteration count (u64); per point its target row (u32), final position,
/// normal (3 × f64 each), planarity (f64), last-iteration channels (u16) and status (u8);
/// the slab points, neighbour-list entries and bytes (u64), the lists' and flow's seconds
/// (f64), the point updates and filter updates done and without the taper (4 × u64,
/// [`Updates`] in declaration order); per iteration the 13 fields of [`IterationStats`] and the 3 of [`StatSums`] in
/// declaration order (counts as u64, the rest f64). Little-endian; floats bit for bit.
pub fn write_result(w: &mut impl Write, r: &TileResult) -> std::io::Result<()> {
    let u = |w: &mut dyn Write, v: u64| w.write_all(&v.to_le_bytes());
    let f = |w: &mut dyn Write, v: f64| w.write_all(&v.to_le_bytes());
    w.write_all(RESULT_MAGIC)?;
    u(w, r.rows.len() as u64)?;
    u(w, r.stats.len() as u64)?;
    for k in 0..r.rows.len() {
        w.write_all(&r.rows[k].to_le_bytes())?;
        for v in r.positions[k].iter().chain(&r.normals[k]) {
            f(w, *v)?;
        }
        f(w, r.planarity[k])?;
        w.write_all(&r.last[k].channels.to_le_bytes())?;
        w.write_all(&[status_code(r.last[k].status)])?;
    }
    u(w, r.slab_points as u64)?;
    u(w, r.neighbor_entries as u64)?;
    u(w, r.neighbor_bytes as u64)?;
    f(w, r.lists_s)?;
    f(w, r.flow_s)?;
    let Updates {
        points,
        points_full,
        filter,
        filter_full,
    } = r.updates;
    for v in [points, points_full, filter, filter_full] {
        u(w, v)?;
    }
    for (s, m) in r.stats.iter().zip(&r.sums) {
        u(w, s.iteration as u64)?;
        f(w, s.mean_abs_delta)?;
        f(w, s.max_abs_delta)?;
        for v in [
            s.moved,
            s.held_no_coverage,
            s.degenerate_normal,
            s.non_finite,
            s.multi_channel,
        ] {
            u(w, v as u64)?;
        }
        f(w, s.mean_channels)?;
        u(w, s.thin_part as u64)?;
        u(w, s.smaller_radius as u64)?;
        u(w, s.scan_triangulated)?;
        u(w, s.point_triangulated)?;
        f(w, m.delta)?;
        u(w, m.channels as u64)?;
        u(w, m.rows as u64)?;
    }
    Ok(())
}

/// Reads what [`write_result`] wrote; refuses another format, a short file or trailing bytes.
pub fn read_result(r: &mut impl Read) -> Result<TileResult, TileFormatError> {
    let mut magic = [0u8; 16];
    r.read_exact(&mut magic)?;
    if &magic != RESULT_MAGIC {
        return Err(TileFormatError::Magic {
            found: magic.to_vec(),
        });
    }
    fn bytes<const N: usize>(r: &mut (impl Read + ?Sized)) -> std::io::Result<[u8; N]> {
        let mut b = [0u8; N];
        r.read_exact(&mut b)?;
        Ok(b)
    }
    let u = |r: &mut dyn Read| -> std::io::Result<u64> { Ok(u64::from_le_bytes(bytes(&mut *r)?)) };
    let f = |r: &mut dyn Read| -> std::io::Result<f64> { Ok(f64::from_le_bytes(bytes(&mut *r)?)) };
    let size = |v: u64, what: &str| {
        usize::try_from(v).map_err(|_| TileFormatError::Bad {
            what: format!("{what} = {v}"),
        })
    };
    let points = size(u(r)?, "point count")?;
    let iterations = size(u(r)?, "iteration count")?;
    let mut out = TileResult::default();
    for _ in 0..points {
        out.rows.push(u32::from_le_bytes(bytes(r)?));
        let mut v = [0.0; 7];
        for x in &mut v {
            *x = f(r)?;
        }
        out.positions.push([v[0], v[1], v[2]]);
        out.normals.push([v[3], v[4], v[5]]);
        out.planarity.push(v[6]);
        let channels = u16::from_le_bytes(bytes(r)?);
        let [code] = bytes::<1>(r)?;
        let status = status_of(code).ok_or_else(|| TileFormatError::Bad {
            what: format!("point status code {code}"),
        })?;
        out.last.push(PointState { channels, status });
    }
    out.slab_points = size(u(r)?, "slab points")?;
    out.neighbor_entries = size(u(r)?, "neighbour entries")?;
    out.neighbor_bytes = size(u(r)?, "neighbour bytes")?;
    out.lists_s = f(r)?;
    out.flow_s = f(r)?;
    out.updates = Updates {
        points: u(r)?,
        points_full: u(r)?,
        filter: u(r)?,
        filter_full: u(r)?,
    };
    for _ in 0..iterations {
        let mut s = IterationStats {
            iteration: size(u(r)?, "iteration")?,
            mean_abs_delta: f(r)?,
            max_abs_delta: f(r)?,
            ..IterationStats::default()
        };
        s.moved = size(u(r)?, "moved")?;
        s.held_no_coverage = size(u(r)?, "held")?;
        s.degenerate_normal = size(u(r)?, "degenerate")?;
        s.non_finite = size(u(r)?, "non-finite")?;
        s.multi_channel = size(u(r)?, "multi-channel")?;
        s.mean_channels = f(r)?;
        s.thin_part = size(u(r)?, "thin part")?;
        s.smaller_radius = size(u(r)?, "smaller radius")?;
        s.scan_triangulated = u(r)?;
        s.point_triangulated = u(r)?;
        out.stats.push(s);
        out.sums.push(StatSums {
            delta: f(r)?,
            channels: size(u(r)?, "channels")?,
            rows: size(u(r)?, "rows")?,
        });
    }
    let mut rest = [0u8; 1];
    if r.read(&mut rest)? != 0 {
        return Err(TileFormatError::Bad {
            what: "bytes after the last iteration".into(),
        });
    }
    Ok(out)
}

/// The cells of a tiled job's tiles (ascending), from its scans' positions alone (no
/// flow): what [`crate::shard::units`] numbers. The same cells as the planning pass's
/// [`layout`], since both cut the target points as given in the job's local frame.
pub fn job_cells(
    spec: &crate::io::config::JobSpec,
    size: f64,
) -> Result<Vec<Cell>, crate::job::JobError> {
    let input = crate::job::target_positions(spec)?;
    let mut cells: Vec<Cell> = input.iter().map(|p| cell_of(p, size)).collect();
    cells.sort_unstable();
    cells.dedup();
    Ok(cells)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_are_floors_from_the_origin() {
        assert_eq!(cell_of(&[0.0, 0.49, -0.01], 0.5), [0, 0, -1]);
        assert_eq!(cell_of(&[1.0, -1.0, 2.3], 0.5), [2, -2, 4]);
        assert_eq!(box_distance(&[0.25, 0.25, 0.25], [0, 0, 0], 0.5), 0.0);
        assert!((box_distance(&[-0.3, 0.25, 0.9], [0, 0, 0], 0.5) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn every_row_is_in_exactly_one_interior() {
        let input: Vec<[f64; 3]> = (0..1000)
            .map(|i| {
                let x = i as f64 * 0.013;
                [x.sin() * 2.0, (x * 1.7).cos() * 1.5, x % 1.1 - 0.5]
            })
            .collect();
        let l = layout(&input, 0.4);
        let mut seen = vec![0; input.len()];
        for (cell, rows) in l.cells.iter().zip(&l.interior) {
            assert!(rows.windows(2).all(|w| w[0] < w[1]));
            for &t in rows {
                assert_eq!(cell_of(&input[t as usize], 0.4), *cell);
                seen[t as usize] += 1;
            }
        }
        assert!(seen.iter().all(|&n| n == 1));
        assert!(l.cells.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn halos_take_exactly_the_rows_within_the_width() {
        // A line of points 1/64 apart on x (exact in binary); tile [0, 1) with a 1/4 halo.
        let pts: Vec<[f64; 3]> = (-64..128).map(|i| [i as f64 / 64.0, 0.0, 0.0]).collect();
        let l = layout(&pts, 1.0);
        let buckets = StartBuckets::new(pts.len(), 1.0, |t| pts[t]);
        let k = l.cells.iter().position(|c| *c == [0, 0, 0]).unwrap();
        let (rows, mask) = buckets.tile_rows(l.cells[k], &l.interior[k], 0.25, |t| pts[t]);
        let xs: Vec<f64> = rows.iter().map(|&t| pts[t as usize][0]).collect();
        assert!(xs.iter().all(|&x| (-0.25..=1.25).contains(&x)));
        assert_eq!(rows.len(), 16 + 64 + 17);
        assert_eq!(mask.iter().filter(|&&m| m).count(), 64);
        for (&t, &m) in rows.iter().zip(&mask) {
            let x = pts[t as usize][0];
            assert_eq!(m, cell_of(&pts[t as usize], 1.0) == [0, 0, 0], "x = {x}");
        }
        // A halo wider than the line takes all of it.
        let (all, _) = buckets.tile_rows(l.cells[k], &l.interior[k], 10.0, |t| pts[t]);
        assert_eq!(all.len(), pts.len());
    }

    #[test]
    fn tile_results_round_trip_bit_for_bit() {
        let stats = IterationStats {
            iteration: 1,
            mean_abs_delta: 0.25,
            max_abs_delta: 1.5,
            moved: 3,
            held_no_coverage: 1,
            degenerate_normal: 0,
            non_finite: 0,
            multi_channel: 2,
            mean_channels: 1.75,
            thin_part: 1,
            smaller_radius: 0,
            scan_triangulated: 7,
            point_triangulated: 9,
        };
        let r = TileResult {
            rows: vec![3, 8],
            positions: vec![[0.1, -0.2, 1e-300], [f64::MAX, -0.0, 3.0]],
            normals: vec![[0.0, 0.0, 1.0], [0.6, 0.8, 0.0]],
            planarity: vec![0.01, 0.5],
            last: vec![
                PointState {
                    channels: 2,
                    status: Status::Moved,
                },
                PointState {
                    channels: 0,
                    status: Status::Degenerate,
                },
            ],
            stats: vec![
                stats.clone(),
                IterationStats {
                    iteration: 2,
                    ..stats
                },
            ],
            sums: vec![
                StatSums {
                    delta: 0.75,
                    channels: 7,
                    rows: 4,
                };
                2
            ],
            slab_points: 1,
            neighbor_entries: 40,
            neighbor_bytes: 400,
            lists_s: 0.5,
            flow_s: 1.25,
            updates: Updates {
                points: 10,
                points_full: 12,
                filter: 30,
                filter_full: 36,
            },
        };
        let mut bytes = Vec::new();
        write_result(&mut bytes, &r).unwrap();
        assert_eq!(bytes.len(), 16 + 16 + 2 * 63 + 72 + 2 * 16 * 8);
        assert_eq!(read_result(&mut bytes.as_slice()).unwrap(), r);
        // Truncated, extended or of another version: refused.
        assert!(read_result(&mut &bytes[..bytes.len() - 1]).is_err());
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(read_result(&mut longer.as_slice()).is_err());
        let mut other = bytes.clone();
        other[14] = b'1';
        let e = read_result(&mut other.as_slice()).unwrap_err().to_string();
        assert!(e.contains("beltrami-tile/2"), "{e}");
    }
}
