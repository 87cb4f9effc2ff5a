//! E57 scan sets (ASTM E2807) through the `e57` crate: every `Data3D` is one scan, its
//! `pose` the scan's pose.
//!
//! Reading keeps each record of the point prototype as it is (raw values, column by
//! column), so that a scan written back ([`stage_e57`]) has the same prototype, names,
//! poses, limits and attributes, with only the coordinates of moved points re-encoded. A
//! point whose output position equals its input position bit for bit keeps its raw
//! coordinate values. Points with an invalid state (`cartesianInvalidState` or
//! `sphericalInvalidState` not 0) or non-finite coordinates are not part of the scan's
//! cloud: they are not denoised and are written back unchanged.
//!
//! In the cloud handed to the pipeline: Cartesian coordinates are used when the prototype
//! has them, spherical ones (range, azimuth, elevation, converted to x, y, z) otherwise;
//! the other records become columns (`intensity`, `red`, `green`, `blue`, `row_index`,
//! `column_index`, `return_index`, `return_count`, `timestamp`, `is_*_invalid`, and
//! extension records as `<namespace>_<name>`, this crate's own `beltrami:` namespace
//! without prefix), so that PLY outputs carry them.

use std::collections::HashMap;
use std::io::{Cursor, Read, Seek, Write};
use std::path::{Path, PathBuf};

use e57::{
    E57Reader, E57Writer, Extension, PointCloud, Quaternion, Record, RecordDataType, RecordName,
    RecordValue, Transform, Translation,
};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion};

use crate::io::atomic::{self, Staged};
use crate::io::ply::{Column, ColumnData, Encoding, PlyCloud, ScalarType};
use crate::scanset::Pose;

/// Namespace of the extension records this crate writes for PLY properties that E57 has
/// no standard record for.
pub const BELTRAMI_NAMESPACE: &str = "beltrami";
/// The URL declared for [`BELTRAMI_NAMESPACE`].
pub const BELTRAMI_URL: &str = "https://github.com/beltrami/beltrami/docs/formats.md";

/// Why an E57 file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum E57Error {
    /// The file could not be opened or parsed (bad signature, CRC, XML).
    #[error("{}: cannot read the E57 file: {message}", .path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// What the `e57` crate said.
        message: String,
    },
    /// A scan's points could not be read (a CRC or packet error in its binary section).
    #[error("{}: Data3D {index} ('{scan}'): cannot read its points: {message}", .path.display())]
    Points {
        /// The file.
        path: PathBuf,
        /// Data3D index.
        index: usize,
        /// Its name.
        scan: String,
        /// What the `e57` crate said.
        message: String,
    },
    /// A scan is unusable: no coordinates, no points, a missing or bad pose.
    #[error("{}: Data3D {index} ('{scan}'): {message}", .path.display())]
    Scan {
        /// The file.
        path: PathBuf,
        /// Data3D index.
        index: usize,
        /// Its name.
        scan: String,
        /// What is wrong and what was expected.
        message: String,
    },
    /// The file has no `Data3D`.
    #[error("{}: the E57 file has no Data3D (no point cloud); expected at least one scan", .path.display())]
    NoScans {
        /// The file.
        path: PathBuf,
    },
    /// A `scans:` selection names no scan of the file.
    #[error("{}: no Data3D named or numbered '{wanted}' (scans: {known})", .path.display())]
    NoSuchScan {
        /// The file.
        path: PathBuf,
        /// The name or index asked for.
        wanted: String,
        /// The scans the file has.
        known: String,
    },
    /// Writing failed.
    #[error("{}: cannot write the E57 file: scan '{scan}': {message}", .path.display())]
    Write {
        /// The output file.
        path: PathBuf,
        /// The scan being written.
        scan: String,
        /// What failed.
        message: String,
    },
}

/// One `Data3D` as listed in the file's XML (no points read).
#[derive(Debug, Clone)]
pub struct E57ScanInfo {
    /// Data3D index in the file.
    pub index: usize,
    /// The scan's name in beltrami: the Data3D's `name` made file-name safe, or
    /// `scan<index>`; unique within the file.
    pub name: String,
    /// The Data3D's own `name`, if any.
    pub e57_name: Option<String>,
    /// Sensor (Data3D) frame to file frame; identity when the file has one Data3D without
    /// a pose.
    pub pose: Pose,
    /// Records (points, valid or not) the file declares.
    pub records: u64,
}

/// What a scan read from an E57 file keeps to be written back.
#[derive(Debug, Clone)]
pub struct E57Scan {
    /// Data3D index in the input file.
    pub index: usize,
    /// The Data3D's metadata and prototype, as read.
    pub pointcloud: PointCloud,
    /// Extensions declared by the input file (for its extension records).
    pub extensions: Vec<Extension>,
    /// Raw values, one vector per prototype record, one value per record of the file.
    pub values: Vec<Vec<RecordValue>>,
    /// For each point of the cloud, its record index in the file.
    pub rows: Vec<usize>,
    /// Which coordinates the cloud's positions came from.
    pub spherical: bool,
}

/// A scan read from an E57 file.
#[derive(Debug, Clone)]
pub struct E57Read {
    /// Positions (Data3D frame) of the valid points, and their attributes as columns.
    pub cloud: PlyCloud,
    /// What is needed to write the scan back.
    pub scan: E57Scan,
    /// Notes (invalid points left out, records not carried to PLY).
    pub notes: Vec<String>,
}

fn file_error(path: &Path, e: e57::Error) -> E57Error {
    E57Error::File {
        path: path.to_path_buf(),
        message: error_text(&e),
    }
}

/// The error with its sources, on one line.
fn error_text(e: &e57::Error) -> String {
    let mut text = e.to_string();
    let mut source = std::error::Error::source(e);
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}

/// A name safe as a file name: ASCII letters, digits, `_`, `-` and `.` kept, other
/// characters replaced by `_`.
fn safe_name(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let s = s.trim_matches('.').to_string();
    if s.is_empty() || s.len() > 100 {
        String::new()
    } else {
        s
    }
}

/// Unique beltrami names for the Data3D of a file.
fn scan_names(pcs: &[PointCloud]) -> Vec<String> {
    let mut names: Vec<String> = Vec::with_capacity(pcs.len());
    for (i, pc) in pcs.iter().enumerate() {
        let mut n = pc.name.as_deref().map(safe_name).unwrap_or_default();
        if n.is_empty() {
            n = format!("scan{i}");
        }
        if names.contains(&n) {
            n = format!("{n}-{i}");
        }
        names.push(n);
    }
    names
}

fn pose_of(
    path: &Path,
    index: usize,
    name: &str,
    pc: &PointCloud,
    several: bool,
) -> Result<Pose, E57Error> {
    let scan_error = |message: String| E57Error::Scan {
        path: path.to_path_buf(),
        index,
        scan: name.to_string(),
        message,
    };
    match &pc.transform {
        Some(t) => {
            let q = &t.rotation;
            let tr = &t.translation;
            Pose::from_translation_quaternion([tr.x, tr.y, tr.z], [q.x, q.y, q.z, q.w]).map_err(
                |e| {
                    scan_error(format!(
                        "bad pose: {e}; expected a finite translation and a non-zero quaternion"
                    ))
                },
            )
        }
        None if several => Err(scan_error(
            "has no pose; each scan of a registered set needs one (a `pose` with rotation and translation in its Data3D)"
                .to_string(),
        )),
        None => Ok(Pose::identity()),
    }
}

/// Lists the `Data3D` of an E57 file with their names and poses, reading only the header
/// and the XML. A file with several `Data3D` must give each a pose.
pub fn list_scans(path: &Path) -> Result<Vec<E57ScanInfo>, E57Error> {
    let reader = E57Reader::from_file(path).map_err(|e| file_error(path, e))?;
    let pcs = reader.pointclouds();
    if pcs.is_empty() {
        return Err(E57Error::NoScans {
            path: path.to_path_buf(),
        });
    }
    let names = scan_names(&pcs);
    let several = pcs.len() > 1;
    pcs.iter()
        .enumerate()
        .map(|(i, pc)| {
            Ok(E57ScanInfo {
                index: i,
                pose: pose_of(path, i, &names[i], pc, several)?,
                name: names[i].clone(),
                e57_name: pc.name.clone(),
                records: pc.records,
            })
        })
        .collect()
}

/// The scans of `scans` that `wanted` (names, E57 names or indices) selects, in the order
/// given; all of them, in file order, when `wanted` is empty.
pub fn select_scans(
    path: &Path,
    scans: &[E57ScanInfo],
    wanted: &[String],
) -> Result<Vec<E57ScanInfo>, E57Error> {
    if wanted.is_empty() {
        return Ok(scans.to_vec());
    }
    wanted
        .iter()
        .map(|w| {
            scans
                .iter()
                .find(|s| &s.name == w || s.e57_name.as_deref() == Some(w.as_str()))
                .or_else(|| w.parse::<usize>().ok().and_then(|i| scans.get(i)))
                .cloned()
                .ok_or_else(|| E57Error::NoSuchScan {
                    path: path.to_path_buf(),
                    wanted: w.clone(),
                    known: scans
                        .iter()
                        .map(|s| format!("{} '{}'", s.index, s.name))
                        .collect::<Vec<_>>()
                        .join(", "),
                })
        })
        .collect()
}

/// A raw value as a number.
fn value_f64(v: &RecordValue, ty: &RecordDataType) -> f64 {
    match (v, ty) {
        (RecordValue::Single(f), _) => f64::from(*f),
        (RecordValue::Double(d), _) => *d,
        (RecordValue::ScaledInteger(i), RecordDataType::ScaledInteger { scale, offset, .. }) => {
            *i as f64 * scale + offset
        }
        (RecordValue::ScaledInteger(i), _) | (RecordValue::Integer(i), _) => *i as f64,
    }
}

/// The PLY column name of a non-coordinate record.
fn column_name(name: &RecordName) -> String {
    match name {
        RecordName::Intensity => "intensity".into(),
        RecordName::ColorRed => "red".into(),
        RecordName::ColorGreen => "green".into(),
        RecordName::ColorBlue => "blue".into(),
        RecordName::RowIndex => "row_index".into(),
        RecordName::ColumnIndex => "column_index".into(),
        RecordName::ReturnIndex => "return_index".into(),
        RecordName::ReturnCount => "return_count".into(),
        RecordName::TimeStamp => "timestamp".into(),
        RecordName::IsIntensityInvalid => "is_intensity_invalid".into(),
        RecordName::IsColorInvalid => "is_color_invalid".into(),
        RecordName::IsTimeStampInvalid => "is_time_stamp_invalid".into(),
        RecordName::CartesianX => "cartesian_x".into(),
        RecordName::CartesianY => "cartesian_y".into(),
        RecordName::CartesianZ => "cartesian_z".into(),
        RecordName::CartesianInvalidState => "cartesian_invalid_state".into(),
        RecordName::SphericalRange => "spherical_range".into(),
        RecordName::SphericalAzimuth => "spherical_azimuth".into(),
        RecordName::SphericalElevation => "spherical_elevation".into(),
        RecordName::SphericalInvalidState => "spherical_invalid_state".into(),
        RecordName::Unknown { namespace, name } if namespace == BELTRAMI_NAMESPACE => name.clone(),
        RecordName::Unknown { namespace, name } => format!("{namespace}_{name}"),
    }
}

/// The record a PLY column of this name is written as (standard records by name, others
/// in the `beltrami:` namespace).
fn record_name(column: &str) -> RecordName {
    match column {
        "intensity" => RecordName::Intensity,
        "red" => RecordName::ColorRed,
        "green" => RecordName::ColorGreen,
        "blue" => RecordName::ColorBlue,
        "row_index" => RecordName::RowIndex,
        "column_index" => RecordName::ColumnIndex,
        "return_index" => RecordName::ReturnIndex,
        "return_count" => RecordName::ReturnCount,
        "timestamp" => RecordName::TimeStamp,
        "is_intensity_invalid" => RecordName::IsIntensityInvalid,
        "is_color_invalid" => RecordName::IsColorInvalid,
        "is_time_stamp_invalid" => RecordName::IsTimeStampInvalid,
        other => RecordName::Unknown {
            namespace: BELTRAMI_NAMESPACE.into(),
            name: other.into(),
        },
    }
}

/// The smallest PLY integer type holding `[min, max]`; `None` when none does.
fn integer_type(min: i64, max: i64) -> Option<ScalarType> {
    let fits = |lo: i64, hi: i64| min >= lo && max <= hi;
    [
        (ScalarType::U8, 0, i64::from(u8::MAX)),
        (ScalarType::I8, i64::from(i8::MIN), i64::from(i8::MAX)),
        (ScalarType::U16, 0, i64::from(u16::MAX)),
        (ScalarType::I16, i64::from(i16::MIN), i64::from(i16::MAX)),
        (ScalarType::U32, 0, i64::from(u32::MAX)),
        (ScalarType::I32, i64::from(i32::MIN), i64::from(i32::MAX)),
    ]
    .into_iter()
    .find(|&(_, lo, hi)| fits(lo, hi))
    .map(|(t, _, _)| t)
}

/// A record's values as a PLY column.
fn column_of(record: &Record, values: &[RecordValue], rows: &[usize]) -> ColumnData {
    let num = |i: usize| value_f64(&values[i], &record.data_type);
    let int = |i: usize| match values[i] {
        RecordValue::Integer(v) | RecordValue::ScaledInteger(v) => v,
        _ => num(i) as i64,
    };
    match &record.data_type {
        RecordDataType::Single { .. } => {
            ColumnData::F32(rows.iter().map(|&i| num(i) as f32).collect())
        }
        RecordDataType::Integer { min, max } => match integer_type(*min, *max) {
            Some(ScalarType::U8) => ColumnData::U8(rows.iter().map(|&i| int(i) as u8).collect()),
            Some(ScalarType::I8) => ColumnData::I8(rows.iter().map(|&i| int(i) as i8).collect()),
            Some(ScalarType::U16) => ColumnData::U16(rows.iter().map(|&i| int(i) as u16).collect()),
            Some(ScalarType::I16) => ColumnData::I16(rows.iter().map(|&i| int(i) as i16).collect()),
            Some(ScalarType::U32) => ColumnData::U32(rows.iter().map(|&i| int(i) as u32).collect()),
            Some(ScalarType::I32) => ColumnData::I32(rows.iter().map(|&i| int(i) as i32).collect()),
            _ => ColumnData::F64(rows.iter().map(|&i| num(i)).collect()),
        },
        RecordDataType::Double { .. } | RecordDataType::ScaledInteger { .. } => {
            ColumnData::F64(rows.iter().map(|&i| num(i)).collect())
        }
    }
}

fn find(proto: &[Record], name: &RecordName) -> Option<usize> {
    proto.iter().position(|r| &r.name == name)
}

/// Reads Data3D `index` of an E57 file: its valid points (Data3D frame), attributes and
/// pose. Errors name the file, the scan and what was expected.
// Values are column-major: one record index reads several columns.
#[allow(clippy::needless_range_loop)]
pub fn read_scan(path: &Path, index: usize) -> Result<(E57Read, Pose), E57Error> {
    let mut reader = E57Reader::from_file(path).map_err(|e| file_error(path, e))?;
    let pcs = reader.pointclouds();
    if pcs.is_empty() {
        return Err(E57Error::NoScans {
            path: path.to_path_buf(),
        });
    }
    let names = scan_names(&pcs);
    let Some(pc) = pcs.get(index) else {
        return Err(E57Error::NoSuchScan {
            path: path.to_path_buf(),
            wanted: index.to_string(),
            known: format!("{} Data3D, 0 to {}", pcs.len(), pcs.len() - 1),
        });
    };
    let name = &names[index];
    let scan_error = |message: String| E57Error::Scan {
        path: path.to_path_buf(),
        index,
        scan: name.clone(),
        message,
    };
    let pose = pose_of(path, index, name, pc, pcs.len() > 1)?;
    let proto = &pc.prototype;
    let cart = [
        RecordName::CartesianX,
        RecordName::CartesianY,
        RecordName::CartesianZ,
    ]
    .map(|n| find(proto, &n));
    let sph = [
        RecordName::SphericalRange,
        RecordName::SphericalAzimuth,
        RecordName::SphericalElevation,
    ]
    .map(|n| find(proto, &n));
    let (coords, spherical) = match (cart, sph) {
        ([Some(x), Some(y), Some(z)], _) => ([x, y, z], false),
        (_, [Some(r), Some(a), Some(e)]) => ([r, a, e], true),
        _ => {
            return Err(scan_error(
                "has neither Cartesian (cartesianX/Y/Z) nor spherical (sphericalRange/Azimuth/Elevation) coordinates"
                    .to_string(),
            ))
        }
    };
    if pc.records == 0 {
        return Err(scan_error(
            "is empty (recordCount 0); expected at least one point".to_string(),
        ));
    }
    let invalid_state = find(
        proto,
        if spherical {
            &RecordName::SphericalInvalidState
        } else {
            &RecordName::CartesianInvalidState
        },
    );
    let extensions = reader.extensions();
    let n = usize::try_from(pc.records).unwrap_or(usize::MAX);
    let mut values: Vec<Vec<RecordValue>> = proto
        .iter()
        // The declared count is not trusted for the allocation.
        .map(|_| Vec::with_capacity(n.min(1 << 20)))
        .collect();
    let iter = reader.pointcloud_raw(pc).map_err(|e| E57Error::Points {
        path: path.to_path_buf(),
        index,
        scan: name.clone(),
        message: error_text(&e),
    })?;
    for point in iter {
        let point = point.map_err(|e| E57Error::Points {
            path: path.to_path_buf(),
            index,
            scan: name.clone(),
            message: error_text(&e),
        })?;
        if point.len() != proto.len() {
            return Err(scan_error(format!(
                "a point has {} values, the prototype {} records",
                point.len(),
                proto.len()
            )));
        }
        for (col, v) in values.iter_mut().zip(point) {
            col.push(v);
        }
    }
    let total = values.first().map_or(0, Vec::len);
    let mut rows = Vec::with_capacity(total);
    let mut positions = Vec::with_capacity(total);
    let mut non_finite = 0usize;
    for i in 0..total {
        if let Some(s) = invalid_state {
            if value_f64(&values[s][i], &proto[s].data_type) != 0.0 {
                continue;
            }
        }
        let c = coords.map(|k| value_f64(&values[k][i], &proto[k].data_type));
        let p = if spherical {
            let (r, az, el) = (c[0], c[1], c[2]);
            [
                r * el.cos() * az.cos(),
                r * el.cos() * az.sin(),
                r * el.sin(),
            ]
        } else {
            c
        };
        if p.iter().any(|v| !v.is_finite()) {
            non_finite += 1;
            continue;
        }
        rows.push(i);
        positions.push(p);
    }
    let mut notes = Vec::new();
    if rows.is_empty() {
        return Err(scan_error(format!(
            "has no valid point ({total} records, all with an invalid state or non-finite coordinates)"
        )));
    }
    if rows.len() < total {
        notes.push(format!(
            "{}: scan '{name}': {} of {total} points have an invalid state{}; they are not denoised and are written back unchanged to E57 outputs",
            path.display(),
            total - rows.len(),
            if non_finite > 0 {
                format!(" or non-finite coordinates ({non_finite})")
            } else {
                String::new()
            }
        ));
    }
    let all_single = coords
        .iter()
        .all(|&k| matches!(proto[k].data_type, RecordDataType::Single { .. }));
    let position_type = if all_single && !spherical {
        ScalarType::F32
    } else {
        ScalarType::F64
    };
    let skip: Vec<usize> = proto
        .iter()
        .enumerate()
        .filter(|(_, r)| {
            matches!(
                r.name,
                RecordName::CartesianX
                    | RecordName::CartesianY
                    | RecordName::CartesianZ
                    | RecordName::CartesianInvalidState
                    | RecordName::SphericalRange
                    | RecordName::SphericalAzimuth
                    | RecordName::SphericalElevation
                    | RecordName::SphericalInvalidState
            )
        })
        .map(|(k, _)| k)
        .collect();
    let mut columns = Vec::new();
    for (k, r) in proto.iter().enumerate() {
        if skip.contains(&k) {
            continue;
        }
        columns.push(Column {
            name: column_name(&r.name),
            data: column_of(r, &values[k], &rows),
        });
    }
    let cloud = PlyCloud {
        positions,
        position_type,
        columns,
        ignored: Vec::new(),
        encoding: Encoding::BinaryLittleEndian,
        faces: None,
    };
    Ok((
        E57Read {
            cloud,
            scan: E57Scan {
                index,
                pointcloud: pc.clone(),
                extensions,
                values,
                rows,
                spherical,
            },
            notes,
        },
        pose,
    ))
}

/// One scan to write.
#[derive(Debug, Clone, Copy)]
pub struct OutScan<'a> {
    /// Scan name (the Data3D name when the scan did not come from an E57 file).
    pub name: &'a str,
    /// Sensor frame to file frame.
    pub pose: &'a Pose,
    /// Output positions (sensor frame), one per point of `cloud`.
    pub positions: &'a [[f64; 3]],
    /// The scan as read: its positions (to tell moved points) and, for a scan not read
    /// from E57, the columns written as records.
    pub cloud: &'a PlyCloud,
    /// The scan's E57 data when it was read from an E57 file.
    pub source: Option<&'a E57Scan>,
}

/// A 64-bit FNV-1a hash (stable, for deterministic GUIDs).
fn fnv(parts: &[&[u8]]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for p in parts {
        for &b in *p {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
        h ^= 0xff;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// A GUID-shaped string derived from `parts`: the same inputs give the same file.
fn guid(parts: &[&[u8]]) -> String {
    let a = fnv(parts);
    let b = fnv(&[&a.to_le_bytes(), b"beltrami"]);
    format!(
        "{{{:08x}-{:04x}-{:04x}-{:04x}-{:012x}}}",
        a >> 32,
        (a >> 16) & 0xffff,
        a & 0xffff,
        b >> 48,
        b & 0xffff_ffff_ffff
    )
}

/// The E57 transform of a pose (quaternion with w ≥ 0).
fn transform_of(pose: &Pose) -> Transform {
    let m: Matrix3<f64> = pose.rotation;
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    let q = if q.w < 0.0 {
        UnitQuaternion::new_unchecked(-q.into_inner())
    } else {
        q
    };
    let t = &pose.translation;
    Transform {
        rotation: Quaternion {
            w: q.w,
            x: q.i,
            y: q.j,
            z: q.k,
        },
        translation: Translation {
            x: t.x,
            y: t.y,
            z: t.z,
        },
    }
}

/// Encodes `v` as a value of record type `ty`, widening its integer limits if needed.
fn encode(v: f64, ty: &mut RecordDataType) -> RecordValue {
    match ty {
        RecordDataType::Single { .. } => RecordValue::Single(v as f32),
        RecordDataType::Double { .. } => RecordValue::Double(v),
        RecordDataType::ScaledInteger {
            min,
            max,
            scale,
            offset,
        } => {
            let raw = ((v - *offset) / *scale).round() as i64;
            *min = (*min).min(raw);
            *max = (*max).max(raw);
            RecordValue::ScaledInteger(raw)
        }
        RecordDataType::Integer { min, max } => {
            let raw = v.round() as i64;
            *min = (*min).min(raw);
            *max = (*max).max(raw);
            RecordValue::Integer(raw)
        }
    }
}

/// Prototype and values of a scan read from E57, its moved points re-encoded.
fn from_source(scan: &OutScan<'_>, src: &E57Scan) -> (Vec<Record>, Vec<Vec<RecordValue>>) {
    let mut proto = src.pointcloud.prototype.clone();
    let mut values = src.values.clone();
    let cart = [
        RecordName::CartesianX,
        RecordName::CartesianY,
        RecordName::CartesianZ,
    ]
    .map(|n| find(&proto, &n));
    let sph = [
        RecordName::SphericalRange,
        RecordName::SphericalAzimuth,
        RecordName::SphericalElevation,
    ]
    .map(|n| find(&proto, &n));
    for ((&row, out), orig) in src
        .rows
        .iter()
        .zip(scan.positions)
        .zip(&scan.cloud.positions)
    {
        if out.map(f64::to_bits) == orig.map(f64::to_bits) {
            continue;
        }
        if let [Some(x), Some(y), Some(z)] = cart {
            for (k, v) in [x, y, z].into_iter().zip(out) {
                values[k][row] = encode(*v, &mut proto[k].data_type);
            }
        }
        if let [Some(r), Some(a), Some(e)] = sph {
            let range = (out[0] * out[0] + out[1] * out[1] + out[2] * out[2]).sqrt();
            let az = out[1].atan2(out[0]);
            let el = if range > 0.0 {
                (out[2] / range).clamp(-1.0, 1.0).asin()
            } else {
                0.0
            };
            for (k, v) in [r, a, e].into_iter().zip([range, az, el]) {
                values[k][row] = encode(v, &mut proto[k].data_type);
            }
        }
    }
    (proto, values)
}

/// Prototype and values of a scan not read from E57: x, y, z (float or double as its
/// positions), and its columns.
fn from_cloud(scan: &OutScan<'_>) -> (Vec<Record>, Vec<Vec<RecordValue>>, Vec<String>) {
    let mut notes = Vec::new();
    let single = scan.cloud.position_type == ScalarType::F32;
    let coord_type = if single {
        RecordDataType::Single {
            min: None,
            max: None,
        }
    } else {
        RecordDataType::Double {
            min: None,
            max: None,
        }
    };
    let mut proto = Vec::new();
    let mut values = Vec::new();
    for (k, name) in [
        RecordName::CartesianX,
        RecordName::CartesianY,
        RecordName::CartesianZ,
    ]
    .into_iter()
    .enumerate()
    {
        proto.push(Record {
            name,
            data_type: coord_type.clone(),
        });
        values.push(
            scan.positions
                .iter()
                .map(|p| {
                    if single {
                        RecordValue::Single(p[k] as f32)
                    } else {
                        RecordValue::Double(p[k])
                    }
                })
                .collect(),
        );
    }
    let has = |n: &str| scan.cloud.columns.iter().any(|c| c.name == n);
    let rgb = has("red") && has("green") && has("blue");
    for c in &scan.cloud.columns {
        let float = matches!(c.data, ColumnData::F32(_) | ColumnData::F64(_));
        let ours = || RecordName::Unknown {
            namespace: BELTRAMI_NAMESPACE.into(),
            name: c.name.clone(),
        };
        // E57 needs all three colours, and integers for indices and flags; otherwise the
        // property goes to the extension.
        let name = match record_name(&c.name) {
            RecordName::ColorRed | RecordName::ColorGreen | RecordName::ColorBlue if !rgb => ours(),
            RecordName::RowIndex
            | RecordName::ColumnIndex
            | RecordName::ReturnIndex
            | RecordName::ReturnCount
            | RecordName::IsIntensityInvalid
            | RecordName::IsColorInvalid
            | RecordName::IsTimeStampInvalid
                if float =>
            {
                ours()
            }
            other => other,
        };
        if let RecordName::Unknown { name, .. } = &name {
            let ok = !name.is_empty()
                && !name.to_lowercase().starts_with("xml")
                && name
                    .chars()
                    .all(|ch| ch.is_ascii_alphanumeric() || ch == '_' || ch == '-');
            if !ok {
                notes.push(format!(
                    "E57 output, scan '{}': property '{}' left out (not a valid E57 record name)",
                    scan.name, c.name
                ));
                continue;
            }
        }
        let (data_type, vals): (RecordDataType, Vec<RecordValue>) = match &c.data {
            ColumnData::F32(v) => (
                RecordDataType::Single {
                    min: None,
                    max: None,
                },
                v.iter().map(|&x| RecordValue::Single(x)).collect(),
            ),
            ColumnData::F64(v) => (
                RecordDataType::Double {
                    min: None,
                    max: None,
                },
                v.iter().map(|&x| RecordValue::Double(x)).collect(),
            ),
            ColumnData::I8(v) => int_column(v, i8::MIN, i8::MAX),
            ColumnData::U8(v) => int_column(v, u8::MIN, u8::MAX),
            ColumnData::I16(v) => int_column(v, i16::MIN, i16::MAX),
            ColumnData::U16(v) => int_column(v, u16::MIN, u16::MAX),
            ColumnData::I32(v) => int_column(v, i32::MIN, i32::MAX),
            ColumnData::U32(v) => int_column(v, u32::MIN, u32::MAX),
        };
        // E57 wants floating-point colours and intensities with limits; integers are fine.
        let data_type = match (&name, data_type) {
            (
                RecordName::Intensity
                | RecordName::ColorRed
                | RecordName::ColorGreen
                | RecordName::ColorBlue,
                RecordDataType::Single { .. },
            ) => {
                let (lo, hi) = min_max(&vals);
                RecordDataType::Single {
                    min: Some(lo as f32),
                    max: Some(hi as f32),
                }
            }
            (
                RecordName::Intensity
                | RecordName::ColorRed
                | RecordName::ColorGreen
                | RecordName::ColorBlue,
                RecordDataType::Double { .. },
            ) => {
                let (lo, hi) = min_max(&vals);
                RecordDataType::Double {
                    min: Some(lo),
                    max: Some(hi),
                }
            }
            (_, t) => t,
        };
        proto.push(Record { name, data_type });
        values.push(vals);
    }
    (proto, values, notes)
}

fn min_max(v: &[RecordValue]) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for x in v {
        let f = match x {
            RecordValue::Single(f) => f64::from(*f),
            RecordValue::Double(d) => *d,
            RecordValue::ScaledInteger(i) | RecordValue::Integer(i) => *i as f64,
        };
        if f.is_finite() {
            lo = lo.min(f);
            hi = hi.max(f);
        }
    }
    if lo > hi {
        (0.0, 0.0)
    } else {
        (lo, hi)
    }
}

fn int_column<T: Copy + Into<i64>>(v: &[T], lo: T, hi: T) -> (RecordDataType, Vec<RecordValue>) {
    (
        RecordDataType::Integer {
            min: lo.into(),
            max: hi.into(),
        },
        v.iter().map(|&x| RecordValue::Integer(x.into())).collect(),
    )
}

/// Writes `scans` as one E57 file to `w`: a scan read from E57 keeps its prototype,
/// metadata and pose (new GUID, the input's in `originalGuids`); any other scan gets
/// Cartesian coordinates, its columns as records and its pose. Returns notes.
pub fn write_e57_to<W: Read + Write + Seek>(
    w: W,
    path: &Path,
    scans: &[OutScan<'_>],
) -> Result<Vec<String>, E57Error> {
    let mut notes = Vec::new();
    let wrap = |scan: &str, e: e57::Error| E57Error::Write {
        path: path.to_path_buf(),
        scan: scan.to_string(),
        message: error_text(&e),
    };
    let seeds: Vec<String> = scans
        .iter()
        .map(|s| match s.source {
            Some(src) => src.pointcloud.guid.clone().unwrap_or_default(),
            None => s.name.to_string(),
        })
        .collect();
    let seed_bytes: Vec<&[u8]> = seeds.iter().map(|s| s.as_bytes()).collect();
    let file_guid = guid(&seed_bytes);
    let mut writer = E57Writer::new(w, &file_guid).map_err(|e| wrap("", e))?;
    let mut registered: HashMap<String, String> = HashMap::new();
    let mut register =
        |writer: &mut E57Writer<W>, ext: Extension, scan: &str| -> Result<(), E57Error> {
            if registered.contains_key(&ext.namespace) {
                return Ok(());
            }
            registered.insert(ext.namespace.clone(), ext.url.clone());
            writer.register_extension(ext).map_err(|e| wrap(scan, e))
        };
    for (i, scan) in scans.iter().enumerate() {
        if scan.positions.len() != scan.cloud.positions.len() {
            return Err(E57Error::Write {
                path: path.to_path_buf(),
                scan: scan.name.to_string(),
                message: format!(
                    "{} output positions for {} points",
                    scan.positions.len(),
                    scan.cloud.positions.len()
                ),
            });
        }
        let (proto, values) = match scan.source {
            Some(src) => {
                for ext in &src.extensions {
                    register(&mut writer, ext.clone(), scan.name)?;
                }
                from_source(scan, src)
            }
            None => {
                let (p, v, n) = from_cloud(scan);
                notes.extend(n);
                if p.iter()
                    .any(|r| matches!(r.name, RecordName::Unknown { .. }))
                {
                    register(
                        &mut writer,
                        Extension::new(BELTRAMI_NAMESPACE, BELTRAMI_URL),
                        scan.name,
                    )?;
                }
                (p, v)
            }
        };
        let pc_guid = guid(&[seeds[i].as_bytes(), &i.to_le_bytes(), b"data3d"]);
        let mut pw = writer
            .add_pointcloud(&pc_guid, proto)
            .map_err(|e| wrap(scan.name, e))?;
        match scan.source {
            Some(src) => {
                let pc = &src.pointcloud;
                pw.set_name(pc.name.clone());
                pw.set_description(pc.description.clone());
                pw.set_transform(pc.transform.clone());
                pw.set_acquisition_start(pc.acquisition_start.clone());
                pw.set_acquisition_end(pc.acquisition_end.clone());
                pw.set_sensor_vendor(pc.sensor_vendor.clone());
                pw.set_sensor_model(pc.sensor_model.clone());
                pw.set_sensor_serial(pc.sensor_serial.clone());
                pw.set_sensor_hw_version(pc.sensor_hw_version.clone());
                pw.set_sensor_sw_version(pc.sensor_sw_version.clone());
                pw.set_sensor_fw_version(pc.sensor_fw_version.clone());
                pw.set_temperature(pc.temperature);
                pw.set_humidity(pc.humidity);
                pw.set_atmospheric_pressure(pc.atmospheric_pressure);
                if pc.intensity_limits.is_some() {
                    pw.set_intensity_limits(pc.intensity_limits.clone());
                }
                if pc.color_limits.is_some() {
                    pw.set_color_limits(pc.color_limits.clone());
                }
                let mut originals = pc.guid.clone().into_iter().collect::<Vec<_>>();
                if originals.is_empty() {
                    originals = pc.original_guids.clone().unwrap_or_default();
                }
                pw.set_original_guids((!originals.is_empty()).then_some(originals));
            }
            None => {
                pw.set_name(Some(scan.name.to_string()));
                pw.set_transform(Some(transform_of(scan.pose)));
            }
        }
        let records = values.first().map_or(0, Vec::len);
        for r in 0..records {
            let point: Vec<RecordValue> = values.iter().map(|col| col[r].clone()).collect();
            pw.add_point(point).map_err(|e| wrap(scan.name, e))?;
        }
        pw.finalize().map_err(|e| wrap(scan.name, e))?;
    }
    writer.finalize().map_err(|e| wrap("", e))?;
    Ok(notes)
}

/// Writes `scans` as one E57 file to a temporary beside `path`, renamed into place by
/// [`Staged::commit`]. Returns it with the notes.
pub fn stage_e57(path: &Path, scans: &[OutScan<'_>]) -> Result<(Staged, Vec<String>), E57Error> {
    let mut buffer = Cursor::new(Vec::new());
    let notes = write_e57_to(&mut buffer, path, scans)?;
    let bytes = buffer.into_inner();
    let staged = atomic::stage(path, |w| w.write_all(&bytes)).map_err(|e| E57Error::Write {
        path: path.to_path_buf(),
        scan: String::new(),
        message: e.to_string(),
    })?;
    Ok((staged, notes))
}

/// Writes clouds with poses (positions unchanged) as one E57 file, through a temporary
/// renamed into place: PLY + poses to E57.
pub fn write_clouds(path: &Path, clouds: &[(&str, Pose, &PlyCloud)]) -> Result<(), E57Error> {
    let scans: Vec<OutScan<'_>> = clouds
        .iter()
        .map(|(name, pose, cloud)| OutScan {
            name,
            pose,
            positions: &cloud.positions,
            cloud,
            source: None,
        })
        .collect();
    let (staged, _) = stage_e57(path, &scans)?;
    staged.commit().map_err(|e| E57Error::Write {
        path: path.to_path_buf(),
        scan: String::new(),
        message: e.to_string(),
    })
}

/// Reads every scan of an E57 file (all Data3D, file order) with its info.
pub fn read_all(path: &Path) -> Result<Vec<(E57ScanInfo, E57Read)>, E57Error> {
    let infos = list_scans(path)?;
    infos
        .into_iter()
        .map(|info| {
            let (read, _) = read_scan(path, info.index)?;
            Ok((info, read))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud_with_columns(n: usize) -> PlyCloud {
        let positions: Vec<[f64; 3]> = (0..n)
            .map(|i| {
                let t = i as f64 * 0.37;
                [t.sin() * 1.5 + 1e-3 * t, t.cos() * 0.25, t * 0.01 - 3.0]
            })
            .collect();
        let mut c = PlyCloud::new(positions, ScalarType::F64);
        c.columns.push(Column {
            name: "intensity".into(),
            data: ColumnData::F32((0..n).map(|i| i as f32 * 0.5).collect()),
        });
        for (k, name) in ["red", "green", "blue"].iter().enumerate() {
            c.columns.push(Column {
                name: name.to_string(),
                data: ColumnData::U8((0..n).map(|i| ((i * 7 + k * 50) % 256) as u8).collect()),
            });
        }
        c.columns.push(Column {
            name: "row_index".into(),
            data: ColumnData::U16((0..n).map(|i| (i / 10) as u16).collect()),
        });
        c.columns.push(Column {
            name: "confidence".into(),
            data: ColumnData::I16((0..n).map(|i| i as i16 - 50).collect()),
        });
        c
    }

    fn assert_same(a: &PlyCloud, b: &PlyCloud) {
        assert_eq!(a.positions.len(), b.positions.len());
        for (p, q) in a.positions.iter().zip(&b.positions) {
            assert_eq!(p.map(f64::to_bits), q.map(f64::to_bits));
        }
        assert_eq!(a.position_type, b.position_type);
        assert_eq!(a.columns.len(), b.columns.len(), "{:?}", b.columns);
        for c in &a.columns {
            let d = b.columns.iter().find(|d| d.name == c.name).unwrap();
            assert_eq!(c.data, d.data, "column {}", c.name);
        }
    }

    #[test]
    fn clouds_round_trip_bit_for_bit_with_poses() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("set.e57");
        let a = cloud_with_columns(100);
        let mut b = cloud_with_columns(30);
        b.position_type = ScalarType::F32;
        for p in &mut b.positions {
            *p = p.map(|v| f64::from(v as f32));
        }
        b.columns.retain(|c| c.name != "confidence");
        let pa = Pose::from_translation_quaternion([1.0, -2.0, 0.5], [0.1, 0.2, 0.3, 0.9]).unwrap();
        let pb = Pose::from_translation_quaternion([5e5, 4e6, 10.0], [0.0, 0.0, 0.0, 1.0]).unwrap();
        write_clouds(&path, &[("a", pa, &a), ("b scan", pb, &b)]).unwrap();
        let scans = list_scans(&path).unwrap();
        assert_eq!(scans.len(), 2);
        assert_eq!(scans[0].name, "a");
        assert_eq!(scans[1].name, "b_scan");
        assert_eq!(scans[1].e57_name.as_deref(), Some("b scan"));
        for (info, pose) in scans.iter().zip([pa, pb]) {
            assert!((info.pose.rotation - pose.rotation).norm() < 1e-15);
            assert_eq!(info.pose.translation, pose.translation);
        }
        let (ra, _) = read_scan(&path, 0).unwrap();
        let (rb, _) = read_scan(&path, 1).unwrap();
        assert_same(&a, &ra.cloud);
        assert_same(&b, &rb.cloud);
        // Written twice: the same bytes (deterministic GUIDs).
        let other = dir.path().join("again.e57");
        write_clouds(&other, &[("a", pa, &a), ("b scan", pb, &b)]).unwrap();
        assert_eq!(
            std::fs::read(&path).unwrap(),
            std::fs::read(&other).unwrap()
        );
    }

    #[test]
    fn e57_written_back_keeps_unmoved_points_and_reencodes_moved_ones() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("in.e57");
        let a = cloud_with_columns(50);
        write_clouds(&path, &[("a", Pose::identity(), &a)]).unwrap();
        let (read, pose) = read_scan(&path, 0).unwrap();
        let mut moved = read.cloud.positions.clone();
        moved[3][2] += 0.125;
        let out = dir.path().join("out.e57");
        let (staged, _) = stage_e57(
            &out,
            &[OutScan {
                name: "a",
                pose: &pose,
                positions: &moved,
                cloud: &read.cloud,
                source: Some(&read.scan),
            }],
        )
        .unwrap();
        staged.commit().unwrap();
        let (back, _) = read_scan(&out, 0).unwrap();
        assert_eq!(back.cloud.positions, moved);
        assert_eq!(back.cloud.columns, read.cloud.columns);
        let pc = &back.scan.pointcloud;
        assert_eq!(pc.name.as_deref(), Some("a"));
        assert_eq!(
            pc.original_guids.as_deref(),
            Some(&[read.scan.pointcloud.guid.clone().unwrap()][..])
        );
    }

    #[test]
    fn float_indices_and_lone_colours_go_to_the_extension() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f.e57");
        let mut c = PlyCloud::new(vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.5]], ScalarType::F64);
        for (name, data) in [
            ("row_index", ColumnData::F32(vec![0.5, 1.5])),
            ("blue", ColumnData::U8(vec![1, 2])),
            ("column_index", ColumnData::I32(vec![-1, 7])),
        ] {
            c.columns.push(Column {
                name: name.into(),
                data,
            });
        }
        write_clouds(&path, &[("s", Pose::identity(), &c)]).unwrap();
        let (r, _) = read_scan(&path, 0).unwrap();
        assert_same(&c, &r.cloud);
        let proto = &r.scan.pointcloud.prototype;
        assert!(proto.iter().any(|p| p.name == RecordName::ColumnIndex));
        assert!(!proto.iter().any(|p| p.name == RecordName::RowIndex));
    }

    #[test]
    fn scaled_integer_coordinates_keep_raw_values_unless_moved() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("si.e57");
        {
            let mut w = E57Writer::from_file(&path, "file").unwrap();
            let mut proto: Vec<Record> = [
                RecordName::CartesianX,
                RecordName::CartesianY,
                RecordName::CartesianZ,
            ]
            .map(|name| Record {
                name,
                data_type: RecordDataType::ScaledInteger {
                    min: -100_000,
                    max: 100_000,
                    scale: 0.001,
                    offset: 10.0,
                },
            })
            .to_vec();
            for name in [
                RecordName::ColorRed,
                RecordName::ColorGreen,
                RecordName::ColorBlue,
            ] {
                proto.push(Record {
                    name,
                    data_type: RecordDataType::Integer { min: 0, max: 255 },
                });
            }
            let mut pc = w.add_pointcloud("pc", proto).unwrap();
            for i in 0..30i64 {
                let mut v: Vec<RecordValue> = [i * 7 - 100, i * 3, -i]
                    .map(RecordValue::ScaledInteger)
                    .to_vec();
                v.extend([i, 2 * i, 255 - i].map(RecordValue::Integer));
                pc.add_point(v).unwrap();
            }
            pc.finalize().unwrap();
            w.finalize().unwrap();
        }
        let (r, pose) = read_scan(&path, 0).unwrap();
        assert_eq!(r.cloud.position_type, ScalarType::F64);
        assert_eq!(
            r.cloud.positions[2],
            [-86.0 * 0.001 + 10.0, 0.006 + 10.0, -0.002 + 10.0]
        );
        let red = r.cloud.columns.iter().find(|c| c.name == "red").unwrap();
        assert_eq!(red.data, ColumnData::U8((0..30).collect()));
        let mut moved = r.cloud.positions.clone();
        moved[5][0] += 0.0104; // 10.4 raw units: 10 after rounding
        moved[6][1] = 10.0 + 200.0; // past the declared maximum: the maximum widens
        let out = dir.path().join("out.e57");
        let (staged, _) = stage_e57(
            &out,
            &[OutScan {
                name: "s",
                pose: &pose,
                positions: &moved,
                cloud: &r.cloud,
                source: Some(&r.scan),
            }],
        )
        .unwrap();
        staged.commit().unwrap();
        let (back, _) = read_scan(&out, 0).unwrap();
        for (i, (a, b)) in r.scan.values[0]
            .iter()
            .zip(&back.scan.values[0])
            .enumerate()
        {
            let want = if i == 5 {
                RecordValue::ScaledInteger(5 * 7 - 100 + 10)
            } else {
                a.clone()
            };
            assert_eq!(b, &want, "x of point {i}");
        }
        assert_eq!(back.scan.values[1][6], RecordValue::ScaledInteger(200_000));
        assert!(matches!(
            back.scan.pointcloud.prototype[1].data_type,
            RecordDataType::ScaledInteger { max: 200_000, .. }
        ));
        assert_eq!(back.scan.values[3..], r.scan.values[3..]);
    }

    #[test]
    fn scaled_integer_limits_widen_for_moved_points() {
        let mut ty = RecordDataType::ScaledInteger {
            min: 0,
            max: 10,
            scale: 0.01,
            offset: 1.0,
        };
        assert_eq!(encode(1.05, &mut ty), RecordValue::ScaledInteger(5));
        assert_eq!(encode(2.0, &mut ty), RecordValue::ScaledInteger(100));
        assert_eq!(encode(0.5, &mut ty), RecordValue::ScaledInteger(-50));
        assert!(matches!(
            ty,
            RecordDataType::ScaledInteger {
                min: -50,
                max: 100,
                ..
            }
        ));
    }

    #[test]
    fn names_are_safe_and_unique() {
        let mk = |n: Option<&str>| {
            let mut pc = PointCloud::default();
            pc.name = n.map(String::from);
            pc
        };
        let names = scan_names(&[
            mk(Some("Scan 1")),
            mk(None),
            mk(Some("Scan 1")),
            mk(Some("..")),
        ]);
        assert_eq!(names, ["Scan_1", "scan1", "Scan_1-2", "scan3"]);
    }

    #[test]
    fn integer_types_are_the_smallest_that_fit() {
        assert_eq!(integer_type(0, 255), Some(ScalarType::U8));
        assert_eq!(integer_type(-66, 66), Some(ScalarType::I8));
        assert_eq!(integer_type(0, 65535), Some(ScalarType::U16));
        assert_eq!(integer_type(-1, 40000), Some(ScalarType::I32));
        assert_eq!(integer_type(0, 1 << 40), None);
    }

    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        /// Any finite positions, float or double, with an integer column: back bit for bit.
        #[test]
        fn prop_clouds_round_trip(
            points in prop::collection::vec(prop::array::uniform3(-1e7f64..1e7), 1..40),
            single in any::<bool>(),
            ids in prop::collection::vec(any::<u16>(), 40),
        ) {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("p.e57");
            let mut c = PlyCloud::new(points.clone(), ScalarType::F64);
            if single {
                c.position_type = ScalarType::F32;
                for p in &mut c.positions {
                    *p = p.map(|v| f64::from(v as f32));
                }
            }
            c.columns.push(Column {
                name: "label".into(),
                data: ColumnData::U16(ids[..points.len()].to_vec()),
            });
            write_clouds(&path, &[("s", Pose::identity(), &c)]).unwrap();
            let (r, _) = read_scan(&path, 0).unwrap();
            assert_same(&c, &r.cloud);
        }

        /// Mutated and truncated E57 files give `Ok` or `Err`, never a panic.
        #[test]
        fn prop_mutated_files_never_panic(
            which in 0usize..3,
            edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
            cut in any::<prop::sample::Index>(),
            truncate in any::<bool>(),
        ) {
            let files: [&[u8]; 3] = [
                include_bytes!("../../tests/fixtures/e57/tiny_spherical.e57"),
                include_bytes!("../../tests/fixtures/e57/scaled_integer_intensity.e57"),
                include_bytes!("../../tests/fixtures/e57/tiny_pc_with_extension.e57"),
            ];
            let mut bytes = files[which].to_vec();
            for (at, b) in &edits {
                let i = at.index(bytes.len());
                bytes[i] = *b;
            }
            if truncate {
                bytes.truncate(cut.index(bytes.len() + 1));
            }
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("m.e57");
            std::fs::write(&path, &bytes).unwrap();
            let _ = read_all(&path);
        }
    }

    #[test]
    fn transforms_keep_the_rotation() {
        let p =
            Pose::from_translation_quaternion([1.0, 2.0, 3.0], [-0.5, 0.5, -0.5, -0.5]).unwrap();
        let t = transform_of(&p);
        assert!(t.rotation.w >= 0.0);
        let q = &t.rotation;
        let back =
            Pose::from_translation_quaternion([1.0, 2.0, 3.0], [q.x, q.y, q.z, q.w]).unwrap();
        assert!((back.rotation - p.rotation).norm() < 1e-15);
    }
}
