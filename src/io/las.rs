//! LAS and LAZ point clouds through the `las` crate (`laz` feature).
//!
//! A file is read whole: its header (version, point format, scale and offset, GUID,
//! system identifier, VLRs and EVLRs, CRS among them) and every point record as raw bytes.
//! Scans are either the points of one `point_source_id` each (flight strips, scan
//! positions; [`point_source_ids`]) or the whole file. Writing ([`stage_las`]) copies each
//! record's bytes and replaces only the X, Y, Z integers of moved points (re-encoded with
//! the output header's scale and offset); a point whose output position equals its input
//! position bit for bit keeps its record unchanged.
//!
//! In the cloud handed to the pipeline, positions are `scale · X + offset` in the file's
//! coordinates (for a strip, the world: the pose is the identity and the job's local origin
//! keeps survey coordinates precise), and the point fields become columns (`intensity`,
//! `return_number`, `number_of_returns`, `classification`, flags, `scan_angle`,
//! `user_data`, `point_source_id`, `gps_time`, `red`, `green`, `blue`, `nir`) for PLY
//! outputs.

use std::collections::BTreeMap;
use std::io::{BufReader, Cursor, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use las::{Builder, Header, PointData, PointDataBuilder, Reader, Writer};

use crate::io::atomic::{self, Staged};
use crate::io::ply::{Column, ColumnData, Encoding, PlyCloud, ScalarType};

/// Why a LAS/LAZ file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum LasError {
    /// The file could not be opened or its header or points parsed.
    #[error("{}: cannot read the LAS/LAZ file: {message}", .path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// What the `las` crate said.
        message: String,
    },
    /// The file, or the strip asked for, has no points.
    #[error("{}: {what} has no points; expected at least one", .path.display())]
    Empty {
        /// The file.
        path: PathBuf,
        /// The file or the strip.
        what: String,
    },
    /// Writing failed.
    #[error("{}: cannot write the LAS/LAZ file: {message}", .path.display())]
    Write {
        /// The output file.
        path: PathBuf,
        /// What failed, with the scan where one is concerned.
        message: String,
    },
}

/// A LAS/LAZ file as read: header and every point record.
#[derive(Debug)]
pub struct LasFile {
    /// The file.
    pub path: PathBuf,
    /// Its header, VLRs and EVLRs.
    pub header: Header,
    /// Every point record, raw.
    pub points: PointData,
}

/// The points of one scan of a LAS/LAZ file.
#[derive(Debug, Clone)]
pub struct LasScan {
    /// The file they came from.
    pub file: Arc<LasFile>,
    /// Record index of each point of the scan's cloud, in file order.
    pub rows: Vec<usize>,
    /// The strip's `point_source_id`, or `None` for the whole file.
    pub point_source_id: Option<u16>,
}

fn read_error(path: &Path, e: impl std::fmt::Display) -> LasError {
    LasError::File {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Points read per batch by [`read_file`].
const READ_BATCH: u64 = 1 << 20;

/// Reads a LAS or LAZ file whole.
pub fn read_file(path: &Path) -> Result<LasFile, LasError> {
    let file = std::fs::File::open(path).map_err(|e| read_error(path, e))?;
    let mut reader = Reader::new(BufReader::new(file)).map_err(|e| read_error(path, e))?;
    let header = reader.header().clone();
    // In batches, so that a header declaring more points than the file holds costs the
    // points read, not an allocation of the declared count (the LAZ reader sizes its
    // buffer by the count asked for).
    let mut bytes = Vec::new();
    loop {
        let batch = reader
            .read_points(READ_BATCH)
            .map_err(|e| read_error(path, e))?;
        bytes.extend_from_slice(batch.raw_bytes());
        if (batch.len() as u64) < READ_BATCH {
            break;
        }
    }
    let points = PointDataBuilder::new()
        .for_header(&header)
        .build_from_bytes(bytes)
        .map_err(|e| read_error(path, e))?;
    if (points.len() as u64) < header.number_of_points() {
        return Err(read_error(
            path,
            format!(
                "the header declares {} points, the file holds {}",
                header.number_of_points(),
                points.len()
            ),
        ));
    }
    Ok(LasFile {
        path: path.to_path_buf(),
        header,
        points,
    })
}

/// The X, Y, Z integers of record `i`.
fn raw_xyz(points: &PointData, i: usize) -> [i32; 3] {
    let len = points.record_len();
    let b = &points.raw_bytes()[i * len..i * len + 12];
    [0, 4, 8].map(|o| i32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]))
}

/// The `point_source_id` of record `i` (offset 18 in formats 0–5, 20 in 6–10).
fn raw_source_id(points: &PointData, i: usize) -> u16 {
    let len = points.record_len();
    let o = if points.format().is_extended { 20 } else { 18 };
    let b = &points.raw_bytes()[i * len + o..i * len + o + 2];
    u16::from_le_bytes([b[0], b[1]])
}

/// The distinct `point_source_id` of a file with their point counts, ascending.
pub fn point_source_ids(file: &LasFile) -> Vec<(u16, usize)> {
    let mut counts: BTreeMap<u16, usize> = BTreeMap::new();
    for i in 0..file.points.len() {
        *counts.entry(raw_source_id(&file.points, i)).or_default() += 1;
    }
    counts.into_iter().collect()
}

/// The scan name of a strip: `<stem>-<point_source_id>`.
pub fn strip_name(path: &Path, id: u16) -> String {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "las".into());
    format!("{stem}-{id}")
}

/// The cloud of one scan: the strip `point_source_id` of `file`, or the whole file.
pub fn scan_cloud(
    file: &Arc<LasFile>,
    point_source_id: Option<u16>,
) -> Result<(PlyCloud, LasScan), LasError> {
    let points = &file.points;
    let rows: Vec<usize> = (0..points.len())
        .filter(|&i| point_source_id.is_none_or(|id| raw_source_id(points, i) == id))
        .collect();
    if rows.is_empty() {
        return Err(LasError::Empty {
            path: file.path.clone(),
            what: match point_source_id {
                Some(id) => format!("strip point_source_id {id}"),
                None => "the file".to_string(),
            },
        });
    }
    let t = points.transforms();
    let positions: Vec<[f64; 3]> = rows
        .iter()
        .map(|&i| {
            let r = raw_xyz(points, i);
            [t.x.direct(r[0]), t.y.direct(r[1]), t.z.direct(r[2])]
        })
        .collect();
    let all: Vec<las::Point> = points
        .points()
        .collect::<Result<_, _>>()
        .map_err(|e| read_error(&file.path, e))?;
    let pick = |f: &dyn Fn(&las::Point) -> u8| -> ColumnData {
        ColumnData::U8(rows.iter().map(|&i| f(&all[i])).collect())
    };
    let format = points.format();
    let mut columns = vec![
        Column {
            name: "intensity".into(),
            data: ColumnData::U16(rows.iter().map(|&i| all[i].intensity).collect()),
        },
        Column {
            name: "return_number".into(),
            data: pick(&|p| p.return_number),
        },
        Column {
            name: "number_of_returns".into(),
            data: pick(&|p| p.number_of_returns),
        },
        Column {
            name: "classification".into(),
            data: pick(&|p| u8::from(p.classification)),
        },
        Column {
            name: "scan_direction".into(),
            data: pick(&|p| u8::from(p.scan_direction == las::point::ScanDirection::LeftToRight)),
        },
        Column {
            name: "edge_of_flight_line".into(),
            data: pick(&|p| u8::from(p.is_edge_of_flight_line)),
        },
        Column {
            name: "synthetic".into(),
            data: pick(&|p| u8::from(p.is_synthetic)),
        },
        Column {
            name: "key_point".into(),
            data: pick(&|p| u8::from(p.is_key_point)),
        },
        Column {
            name: "withheld".into(),
            data: pick(&|p| u8::from(p.is_withheld)),
        },
    ];
    if format.is_extended {
        columns.push(Column {
            name: "overlap".into(),
            data: pick(&|p| u8::from(p.is_overlap)),
        });
        columns.push(Column {
            name: "scanner_channel".into(),
            data: pick(&|p| p.scanner_channel),
        });
    }
    columns.push(Column {
        name: "scan_angle".into(),
        data: ColumnData::F32(rows.iter().map(|&i| all[i].scan_angle).collect()),
    });
    columns.push(Column {
        name: "user_data".into(),
        data: pick(&|p| p.user_data),
    });
    columns.push(Column {
        name: "point_source_id".into(),
        data: ColumnData::U16(rows.iter().map(|&i| all[i].point_source_id).collect()),
    });
    if format.has_gps_time {
        columns.push(Column {
            name: "gps_time".into(),
            data: ColumnData::F64(
                rows.iter()
                    .map(|&i| all[i].gps_time.unwrap_or(0.0))
                    .collect(),
            ),
        });
    }
    if format.has_color {
        let c = |i: usize| all[i].color.unwrap_or_default();
        for (name, k) in [("red", 0), ("green", 1), ("blue", 2)] {
            columns.push(Column {
                name: name.into(),
                data: ColumnData::U16(
                    rows.iter()
                        .map(|&i| [c(i).red, c(i).green, c(i).blue][k])
                        .collect(),
                ),
            });
        }
    }
    if format.has_nir {
        columns.push(Column {
            name: "nir".into(),
            data: ColumnData::U16(rows.iter().map(|&i| all[i].nir.unwrap_or(0)).collect()),
        });
    }
    let cloud = PlyCloud {
        positions,
        position_type: ScalarType::F64,
        columns,
        ignored: Vec::new(),
        encoding: Encoding::BinaryLittleEndian,
        faces: None,
    };
    Ok((
        cloud,
        LasScan {
            file: Arc::clone(file),
            rows,
            point_source_id,
        },
    ))
}

/// One scan to write.
#[derive(Debug, Clone, Copy)]
pub struct LasOut<'a> {
    /// Scan name, for errors.
    pub name: &'a str,
    /// Output positions (the scan's frame), one per point of `cloud`.
    pub positions: &'a [[f64; 3]],
    /// The scan as read (its positions tell the moved points).
    pub cloud: &'a PlyCloud,
    /// Where its records came from.
    pub source: &'a LasScan,
}

/// Writes `scans` as one LAS (or, when `path` ends in `.laz`, LAZ) file to memory. The
/// header is the first scan's file's (format, scale and offset, VLRs, EVLRs, GUID,
/// identifiers), its counts and bounds recomputed. When all scans come from one file their
/// records keep the file's order; otherwise they follow scan by scan.
pub fn write_las_bytes(path: &Path, scans: &[LasOut<'_>]) -> Result<Vec<u8>, LasError> {
    let fail = |message: String| LasError::Write {
        path: path.to_path_buf(),
        message,
    };
    let Some(first) = scans.first() else {
        return Err(fail("no scan to write".into()));
    };
    let base = &first.source.file;
    let format = *base.points.format();
    let transforms = *base.points.transforms();
    // (file index, record, new X Y Z when moved or re-encoded)
    let files: Vec<&Arc<LasFile>> = {
        let mut v: Vec<&Arc<LasFile>> = Vec::new();
        for s in scans {
            if !v.iter().any(|f| Arc::ptr_eq(f, &s.source.file)) {
                v.push(&s.source.file);
            }
        }
        v
    };
    let mut entries: Vec<(usize, usize, Option<[i32; 3]>)> = Vec::new();
    for s in scans {
        let f = files
            .iter()
            .position(|f| Arc::ptr_eq(f, &s.source.file))
            .unwrap_or(0);
        let file = files[f];
        let mut fmt = *file.points.format();
        fmt.is_compressed = format.is_compressed;
        if fmt != format {
            return Err(fail(format!(
                "scan '{}' ({}) has point format {}, the output {} (from {}); LAS output needs one point format",
                s.name,
                file.path.display(),
                file.points.format().to_u8().unwrap_or(255),
                base.points.format().to_u8().unwrap_or(255),
                base.path.display()
            )));
        }
        if s.positions.len() != s.source.rows.len() || s.cloud.positions.len() != s.positions.len()
        {
            return Err(fail(format!(
                "scan '{}': {} output positions for {} points",
                s.name,
                s.positions.len(),
                s.source.rows.len()
            )));
        }
        let same_transforms = *file.points.transforms() == transforms;
        for ((&row, out), orig) in s
            .source
            .rows
            .iter()
            .zip(s.positions)
            .zip(&s.cloud.positions)
        {
            let unmoved = out.map(f64::to_bits) == orig.map(f64::to_bits);
            let xyz = if unmoved && same_transforms {
                None
            } else {
                let enc = |v: f64, t: &las::Transform, axis: &str| {
                    t.inverse(v).map_err(|_| {
                        fail(format!(
                            "scan '{}': {axis} = {v} does not fit the output's scale {} and offset {} (a 32-bit integer)",
                            s.name, t.scale, t.offset
                        ))
                    })
                };
                Some([
                    enc(out[0], &transforms.x, "x")?,
                    enc(out[1], &transforms.y, "y")?,
                    enc(out[2], &transforms.z, "z")?,
                ])
            };
            entries.push((f, row, xyz));
        }
    }
    if files.len() == 1 {
        entries.sort_by_key(|e| e.1);
    }
    let len = base.points.record_len();
    let mut bytes = Vec::with_capacity(entries.len() * len);
    for (f, row, xyz) in &entries {
        let src = &files[*f].points.raw_bytes()[row * len..(row + 1) * len];
        let start = bytes.len();
        bytes.extend_from_slice(src);
        if let Some(v) = xyz {
            for (k, value) in v.iter().enumerate() {
                bytes[start + 4 * k..start + 4 * k + 4].copy_from_slice(&value.to_le_bytes());
            }
        }
    }
    let compressed = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("laz"));
    let mut builder = Builder::from(base.header.clone());
    builder.point_format.is_compressed = compressed;
    builder.vlrs.retain(|v| !las::laz::is_laszip_vlr(v));
    let header = builder
        .into_header()
        .map_err(|e| fail(format!("header: {e}")))?;
    let mut data_format = format;
    data_format.is_compressed = compressed;
    let data = PointDataBuilder::new()
        .with_format(data_format)
        .with_transforms(transforms)
        .build_from_bytes(bytes)
        .map_err(|e| fail(e.to_string()))?;
    let mut writer =
        Writer::new(Cursor::new(Vec::new()), header).map_err(|e| fail(e.to_string()))?;
    writer
        .write_points(&data)
        .map_err(|e| fail(e.to_string()))?;
    let cursor = writer.into_inner().map_err(|e| fail(e.to_string()))?;
    Ok(cursor.into_inner())
}

/// Writes `scans` to a temporary beside `path`, renamed into place by [`Staged::commit`].
pub fn stage_las(path: &Path, scans: &[LasOut<'_>]) -> Result<Staged, LasError> {
    let bytes = write_las_bytes(path, scans)?;
    atomic::stage(path, |w| w.write_all(&bytes)).map_err(|e| LasError::Write {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Writes clouds as the strips of a new LAS 1.4 (point format 1, or LAZ when `path` ends
/// in `.laz`) through a temporary renamed into place: each `(point_source_id, cloud)` its
/// points with that id, its `intensity` column (integers) and `gps_time` kept when present.
/// Coordinates are stored as `scale · X + offset`, the offset the whole-unit floor of the
/// smallest coordinate.
pub fn write_strips(path: &Path, strips: &[(u16, &PlyCloud)], scale: f64) -> Result<(), LasError> {
    let fail = |message: String| LasError::Write {
        path: path.to_path_buf(),
        message,
    };
    if !(scale.is_finite() && scale > 0.0) {
        return Err(fail(format!("scale {scale}: expected a positive number")));
    }
    let mut lo = [f64::INFINITY; 3];
    for (_, c) in strips {
        for p in &c.positions {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
            }
        }
    }
    let offset = lo.map(|v| if v.is_finite() { v.floor() } else { 0.0 });
    let mut b = Builder::from((1, 4));
    b.point_format = las::point::Format::new(1).map_err(|e| fail(e.to_string()))?;
    b.point_format.is_compressed = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("laz"));
    b.generating_software = format!("beltrami {}", env!("CARGO_PKG_VERSION"));
    let t = |o: f64| las::Transform { scale, offset: o };
    b.transforms = las::Vector {
        x: t(offset[0]),
        y: t(offset[1]),
        z: t(offset[2]),
    };
    let header = b.into_header().map_err(|e| fail(format!("header: {e}")))?;
    let mut writer =
        Writer::new(Cursor::new(Vec::new()), header).map_err(|e| fail(e.to_string()))?;
    for (id, c) in strips {
        let column = |name: &str| c.columns.iter().find(|col| col.name == name);
        let intensity = column("intensity");
        let gps = column("gps_time");
        for (i, p) in c.positions.iter().enumerate() {
            let intensity = match intensity.map(|col| &col.data) {
                Some(ColumnData::U16(v)) => v[i],
                Some(ColumnData::U8(v)) => u16::from(v[i]),
                _ => 0,
            };
            let gps_time = match gps.map(|col| &col.data) {
                Some(ColumnData::F64(v)) => v[i],
                _ => 0.0,
            };
            let point = las::Point {
                x: p[0],
                y: p[1],
                z: p[2],
                intensity,
                return_number: 1,
                number_of_returns: 1,
                point_source_id: *id,
                gps_time: Some(gps_time),
                ..Default::default()
            };
            writer
                .write_point(point)
                .map_err(|e| fail(format!("strip {id}, point {i}: {e}")))?;
        }
    }
    let bytes = writer
        .into_inner()
        .map_err(|e| fail(e.to_string()))?
        .into_inner();
    atomic::write_atomically(path, |w| w.write_all(&bytes)).map_err(|e| fail(e.to_string()))
}

/// Whether `path` names a LAS or LAZ file (by extension).
pub fn is_las_path(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("las") || e.eq_ignore_ascii_case("laz"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A file of `n` points in three strips, point format `format`, survey coordinates.
    pub(crate) fn synthetic(path: &Path, format: u8, n: usize) {
        let mut b = Builder::from((1, 4));
        b.point_format = las::point::Format::new(format).unwrap();
        b.transforms = las::Vector {
            x: las::Transform {
                scale: 0.001,
                offset: 500_000.0,
            },
            y: las::Transform {
                scale: 0.001,
                offset: 4_000_000.0,
            },
            z: las::Transform {
                scale: 0.01,
                offset: 0.0,
            },
        };
        b.vlrs.push(las::Vlr {
            user_id: "beltrami-test".into(),
            record_id: 7,
            description: "a test VLR".into(),
            data: vec![1, 2, 3, 4],
        });
        let header = b.into_header().unwrap();
        let mut w = Writer::from_path(path, header).unwrap();
        for i in 0..n {
            let mut p = las::Point {
                x: 500_000.0 + (i % 17) as f64 * 0.25,
                y: 4_000_000.0 + (i / 17) as f64 * 0.25,
                z: 100.0 + (i as f64 * 0.1).sin(),
                intensity: i as u16 * 3,
                return_number: 1,
                number_of_returns: 1,
                classification: las::point::Classification::Ground,
                point_source_id: (i % 3) as u16 + 10,
                user_data: (i % 251) as u8,
                scan_angle: -5.0,
                ..Default::default()
            };
            let f = las::point::Format::new(format).unwrap();
            if f.has_gps_time {
                p.gps_time = Some(1e5 + i as f64);
            }
            if f.has_color {
                p.color = Some(las::Color::new(i as u16, 2 * i as u16, 3));
            }
            if f.has_nir {
                p.nir = Some(7);
            }
            if f.extra_bytes > 0 {
                p.extra_bytes = vec![0; f.extra_bytes as usize];
            }
            w.write_point(p).unwrap();
        }
        w.close().unwrap();
    }

    #[test]
    fn strips_split_by_point_source_id_and_write_back_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        for format in [0u8, 1, 2, 3, 6, 7, 8] {
            let path = dir.path().join(format!("f{format}.las"));
            synthetic(&path, format, 200);
            let file = Arc::new(read_file(&path).unwrap());
            let ids = point_source_ids(&file);
            assert_eq!(ids, vec![(10, 67), (11, 67), (12, 66)]);
            let scans: Vec<(PlyCloud, LasScan)> = ids
                .iter()
                .map(|&(id, _)| scan_cloud(&file, Some(id)).unwrap())
                .collect();
            let outs: Vec<LasOut<'_>> = scans
                .iter()
                .map(|(c, s)| LasOut {
                    name: "s",
                    positions: &c.positions,
                    cloud: c,
                    source: s,
                })
                .collect();
            let bytes = write_las_bytes(&path, &outs).unwrap();
            assert_eq!(bytes, std::fs::read(&path).unwrap(), "format {format}");
        }
    }

    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        /// Mutated and truncated LAS/LAZ files give `Ok` or `Err`, never a panic.
        #[test]
        fn prop_mutated_files_never_panic(
            which in 0usize..2,
            edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
            cut in any::<prop::sample::Index>(),
            truncate in any::<bool>(),
        ) {
            let files: [(&str, &[u8]); 2] = [
                ("m.las", include_bytes!("../../tests/fixtures/las/autzen.las")),
                ("m.laz", include_bytes!("../../tests/fixtures/las/autzen.laz")),
            ];
            let mut bytes = files[which].1.to_vec();
            for (at, b) in &edits {
                let i = at.index(bytes.len());
                bytes[i] = *b;
            }
            if truncate {
                bytes.truncate(cut.index(bytes.len() + 1));
            }
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join(files[which].0);
            std::fs::write(&path, &bytes).unwrap();
            if let Ok(f) = read_file(&path) {
                let f = Arc::new(f);
                for (id, _) in point_source_ids(&f) {
                    let _ = scan_cloud(&f, Some(id));
                }
            }
        }
    }

    #[test]
    fn a_header_declaring_billions_of_points_is_an_error_not_an_allocation() {
        // The legacy point count (offset 107) and, from LAS 1.4 on, the 64-bit one (247).
        for (name, file) in [
            (
                "big.las",
                &include_bytes!("../../tests/fixtures/las/autzen.las")[..],
            ),
            (
                "big.laz",
                &include_bytes!("../../tests/fixtures/las/autzen.laz")[..],
            ),
        ] {
            let mut bytes = file.to_vec();
            bytes[107..111].copy_from_slice(&u32::MAX.to_le_bytes());
            if bytes[25] >= 4 {
                bytes[247..255].copy_from_slice(&(1u64 << 40).to_le_bytes());
            }
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join(name);
            std::fs::write(&path, &bytes).unwrap();
            let e = read_file(&path).expect_err(name).to_string();
            assert!(e.contains(name), "{e}");
        }
    }

    #[test]
    fn new_strips_read_back_as_scans() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("new.laz");
        let a = PlyCloud::new(vec![[512_000.25, 5_400_000.5, 12.0]; 4], ScalarType::F64);
        let b = PlyCloud::new(vec![[512_001.0, 5_400_001.0, 13.5]; 3], ScalarType::F64);
        write_strips(&path, &[(4, &a), (9, &b)], 0.001).unwrap();
        let file = Arc::new(read_file(&path).unwrap());
        assert_eq!(point_source_ids(&file), vec![(4, 4), (9, 3)]);
        let (c, _) = scan_cloud(&file, Some(9)).unwrap();
        assert_eq!(c.positions, b.positions);
        assert_eq!(file.points.transforms().x.offset, 512_000.0);
    }

    #[test]
    fn moved_points_are_reencoded_with_the_header_scale() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.las");
        synthetic(&path, 3, 50);
        let file = Arc::new(read_file(&path).unwrap());
        let (cloud, scan) = scan_cloud(&file, None).unwrap();
        let mut moved = cloud.positions.clone();
        moved[4][2] += 0.05;
        moved[5][0] = 1e12;
        let out = LasOut {
            name: "a",
            positions: &moved,
            cloud: &cloud,
            source: &scan,
        };
        let err = write_las_bytes(&path, &[out]).unwrap_err().to_string();
        assert!(
            err.contains("scan 'a'") && err.contains("x = 1000000000000"),
            "{err}"
        );
        moved[5][0] = cloud.positions[5][0];
        let out = LasOut {
            name: "a",
            positions: &moved,
            cloud: &cloud,
            source: &scan,
        };
        let laz = dir.path().join("b.laz");
        let bytes = write_las_bytes(&laz, &[out]).unwrap();
        std::fs::write(&laz, bytes).unwrap();
        let back = Arc::new(read_file(&laz).unwrap());
        let (c2, _) = scan_cloud(&back, None).unwrap();
        assert_eq!(c2.columns, cloud.columns);
        assert_eq!(c2.positions[3], cloud.positions[3]);
        assert!((c2.positions[4][2] - moved[4][2]).abs() <= 0.005);
        let user = |h: &Header| -> Vec<las::Vlr> {
            h.vlrs()
                .iter()
                .filter(|v| !las::laz::is_laszip_vlr(v))
                .cloned()
                .collect()
        };
        assert_eq!(user(&back.header), user(&file.header));
        assert_eq!(user(&back.header).len(), 1);
        assert!(back.header.point_format().is_compressed);
    }
}
