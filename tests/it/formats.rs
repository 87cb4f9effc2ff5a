//! E57 and LAS/LAZ in and out: round trips bit for bit, files written by other
//! implementations, the same set as E57 or as PLY + YAML, and clear errors.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use beltrami::io::config::load_config;
use beltrami::io::e57 as be57;
use beltrami::io::las as blas;
use beltrami::io::ply::{ColumnData, PlyCloud};
use beltrami::synthetic::Shape;

use crate::support::*;

const SPHERE: Shape = Shape::Sphere {
    centre: [0.0, 0.0, 0.0],
    radius: 1.0,
};

fn fixture(name: &str) -> PathBuf {
    root().join("tests/fixtures").join(name)
}

fn run_ok(config: &Path) {
    let out = beltrami(&["run", config.to_str().unwrap(), "--quiet"]);
    assert!(out.status.success(), "{}", stderr(&out));
}

fn bits(p: &[[f64; 3]]) -> Vec<[u64; 3]> {
    p.iter().map(|v| v.map(f64::to_bits)).collect()
}

/// The scans of a config's first job: (name, pose, cloud).
fn config_scans(config: &Path) -> Vec<(String, beltrami::scanset::Pose, PlyCloud)> {
    let cfg = load_config(config).unwrap();
    cfg.jobs[0]
        .scans
        .iter()
        .map(|s| (s.name.clone(), s.pose, read(&s.path)))
        .collect()
}

#[test]
fn ply_to_e57_to_ply_keeps_every_coordinate_bit_and_attribute() {
    let set = synth_set(SPHERE, 0.01, 3, 40, 5, "");
    let dir = set.dir.path();
    // PLY + YAML -> E57 through a job that moves nothing.
    let yaml = std::fs::read_to_string(&set.config).unwrap().replace(
        "    output:\n      merged: out/denoised.ply\n      per_scan_dir: out/scans\n",
        "    params: { flow: { iterations: 0 }, registration: off }\n    output:\n      e57: out/set.e57\n",
    );
    let to_e57 = dir.join("to_e57.yaml");
    std::fs::write(&to_e57, yaml).unwrap();
    run_ok(&to_e57);
    let inputs = config_scans(&set.config);
    let e57 = dir.join("out/set.e57");
    let read_back = be57::read_all(&e57).unwrap();
    assert_eq!(read_back.len(), 3);
    for ((name, pose, cloud), (info, r)) in inputs.iter().zip(&read_back) {
        assert_eq!(&info.name, name);
        assert_eq!(bits(&r.cloud.positions), bits(&cloud.positions), "{name}");
        for c in &cloud.columns {
            let d = r.cloud.columns.iter().find(|d| d.name == c.name).unwrap();
            assert_eq!(c.data, d.data, "{name}: {}", c.name);
        }
        assert_eq!(info.pose.translation, pose.translation);
        assert!((info.pose.rotation - pose.rotation).norm() < 1e-14);
    }
    // E57 -> PLY, again moving nothing: the per-scan PLYs are the inputs bit for bit.
    let back = dir.join("back.yaml");
    std::fs::write(
        &back,
        "version: 1\nparams: { noise_sigma: 0.01, flow: { iterations: 0 }, registration: off }\njobs:\n  - name: back\n    e57: out/set.e57\n    output:\n      per_scan_dir: out/back\n",
    )
    .unwrap();
    run_ok(&back);
    for (name, _, cloud) in &inputs {
        let out = read(&dir.join(format!("out/back/{name}.ply")));
        assert_eq!(bits(&out.positions), bits(&cloud.positions), "{name}");
        assert_eq!(out.position_type, cloud.position_type);
        for c in &cloud.columns {
            let d = out.columns.iter().find(|d| d.name == c.name).unwrap();
            assert_eq!(c.data, d.data, "{name}: {}", c.name);
        }
    }
}

#[test]
fn one_e57_with_poses_denoises_like_ply_plus_yaml() {
    let set = synth_set(SPHERE, 0.01, 3, 50, 11, "");
    let dir = set.dir.path();
    let scans = config_scans(&set.config);
    let clouds: Vec<(&str, beltrami::scanset::Pose, &PlyCloud)> =
        scans.iter().map(|(n, p, c)| (n.as_str(), *p, c)).collect();
    let e57 = dir.join("set.e57");
    be57::write_clouds(&e57, &clouds).unwrap();
    // The PLY + YAML set with the very poses the E57 file holds (translation +
    // quaternion): a matrix pose turned into a quaternion is another pose by ~1e-16,
    // enough to flip the flow's discrete choices (coverage, triangulation) at a few points.
    let reader = e57::E57Reader::from_file(&e57).unwrap();
    let mut yaml = String::from(
        "version: 1\nparams:\n  noise_sigma: 0.01\njobs:\n  - name: synth\n    scans:\n",
    );
    for ((name, _, _), pc) in scans.iter().zip(reader.pointclouds()) {
        let t = pc.transform.unwrap();
        let (q, tr) = (t.rotation, t.translation);
        yaml.push_str(&format!(
            "      - {{ path: {name}.ply, translation: [{}, {}, {}], quaternion: [{}, {}, {}, {}] }}\n",
            tr.x, tr.y, tr.z, q.x, q.y, q.z, q.w
        ));
    }
    yaml.push_str("    output:\n      merged: out/denoised.ply\n");
    let ply_config = dir.join("ply.yaml");
    std::fs::write(&ply_config, yaml).unwrap();
    run_ok(&ply_config);
    let config = dir.join("e57.yaml");
    std::fs::write(
        &config,
        "version: 1\nparams:\n  noise_sigma: 0.01\njobs:\n  - name: e57\n    e57: set.e57\n    output:\n      merged: out/e57.ply\n      e57: out/denoised.e57\n",
    )
    .unwrap();
    run_ok(&config);
    let a = read(&dir.join("out/denoised.ply"));
    let b = read(&dir.join("out/e57.ply"));
    assert_eq!(a.positions.len(), b.positions.len());
    let radius = 1.0;
    let worst = a
        .positions
        .iter()
        .zip(&b.positions)
        .map(|(p, q)| (0..3).map(|k| (p[k] - q[k]).abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max);
    assert!(worst <= 1e-9 * radius, "largest difference {worst:e}");
    // Something moved (the comparison is not between two unchanged copies).
    let noisy: Vec<[f64; 3]> = set.noisy_world.iter().flatten().copied().collect();
    let moved = a
        .positions
        .iter()
        .zip(&noisy)
        .filter(|(p, q)| (0..3).any(|k| (p[k] - q[k]).abs() > 1e-4))
        .count();
    assert!(moved > a.positions.len() / 2, "{moved} moved");
    // The denoised E57 has the same Data3D, names and poses; its points are the merged
    // output's once posed.
    let out = be57::read_all(&dir.join("out/denoised.e57")).unwrap();
    assert_eq!(out.len(), 3);
    let mut k = 0;
    for ((info, r), (name, pose, _)) in out.iter().zip(&scans) {
        assert_eq!(&info.name, name);
        assert!((info.pose.rotation - pose.rotation).norm() < 1e-14);
        for p in &r.cloud.positions {
            let w = info.pose.apply(&nalgebra::Vector3::from(*p));
            let q = b.positions[k];
            assert!((0..3).all(|j| (w[j] - q[j]).abs() < 1e-12));
            k += 1;
        }
    }
    assert_eq!(k, b.positions.len());
}

#[test]
fn cli_denoises_an_e57_without_a_config() {
    let set = synth_set(SPHERE, 0.01, 3, 40, 3, "");
    let dir = set.dir.path();
    let scans = config_scans(&set.config);
    let clouds: Vec<(&str, beltrami::scanset::Pose, &PlyCloud)> =
        scans.iter().map(|(n, p, c)| (n.as_str(), *p, c)).collect();
    let e57 = dir.join("set.e57");
    be57::write_clouds(&e57, &clouds).unwrap();
    let before = bytes(&e57);
    for out in ["out.e57", "out.ply"] {
        let path = dir.join(out);
        let o = beltrami(&[
            "denoise",
            e57.to_str().unwrap(),
            "-o",
            path.to_str().unwrap(),
            "--sigma",
            "0.01",
            "--quiet",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(path.exists());
    }
    assert_eq!(bytes(&e57), before, "the input is unchanged");
    // The same bytes whatever the thread count.
    for threads in ["1", "2"] {
        let path = dir.join(format!("threads{threads}.e57"));
        let o = beltrami(&[
            "denoise",
            e57.to_str().unwrap(),
            "-o",
            path.to_str().unwrap(),
            "--sigma",
            "0.01",
            "--threads",
            threads,
            "--quiet",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert_eq!(
            bytes(&path),
            bytes(&dir.join("out.e57")),
            "--threads {threads}"
        );
    }
    let out = be57::read_all(&dir.join("out.e57")).unwrap();
    assert_eq!(out.len(), 3);
    let merged = read(&dir.join("out.ply"));
    assert_eq!(
        merged.positions.len(),
        out.iter()
            .map(|(_, r)| r.cloud.positions.len())
            .sum::<usize>()
    );
}

#[test]
fn foreign_e57_files_are_read_and_written_back_with_their_structure() {
    // tiny_spherical.e57 (libE57Format): 360 spherical points, every odd one invalid.
    let path = fixture("e57/tiny_spherical.e57");
    let (r, pose) = be57::read_scan(&path, 0).unwrap();
    assert_eq!(pose.translation, nalgebra::Vector3::zeros());
    assert!(r.scan.spherical);
    assert_eq!(r.cloud.positions.len(), 180);
    for (k, p) in r.cloud.positions.iter().enumerate() {
        // The generator's own step: 3.14 (not π) over 360.
        #[allow(clippy::approx_constant)]
        let step = 3.14 / 360.0;
        let a = (2 * k) as f64 * step;
        let want = [a.cos() * a.cos(), a.cos() * a.sin(), a.sin()];
        assert!((0..3).all(|j| (p[j] - want[j]).abs() < 1e-12), "{k}: {p:?}");
    }
    // Integer and scaled-integer intensities.
    let (r, _) = be57::read_scan(&fixture("e57/integer_intensity.e57"), 0).unwrap();
    let i = r
        .cloud
        .columns
        .iter()
        .find(|c| c.name == "intensity")
        .unwrap();
    assert_eq!(i.data, ColumnData::I8(vec![-66, 66]));
    assert_eq!(r.cloud.positions[1], [4.4, 5.5, 6.6]);
    let (r, _) = be57::read_scan(&fixture("e57/scaled_integer_intensity.e57"), 0).unwrap();
    let i = r
        .cloud
        .columns
        .iter()
        .find(|c| c.name == "intensity")
        .unwrap();
    let ColumnData::F64(v) = &i.data else {
        panic!("{:?}", i.data)
    };
    assert!(
        (v[0] + 66.6).abs() < 1e-9 && (v[1] - 66.6).abs() < 1e-9,
        "{v:?}"
    );
    // An extension (libE57Format's surface normals).
    let (r, _) = be57::read_scan(&fixture("e57/tiny_pc_with_extension.e57"), 0).unwrap();
    let names: Vec<&str> = r.cloud.columns.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["nor_normalX", "nor_normalY", "nor_normalZ"]);
    // Each written back unchanged: the same prototype and raw values.
    let dir = tempfile::tempdir().unwrap();
    for name in [
        "tiny_spherical",
        "integer_intensity",
        "scaled_integer_intensity",
        "tiny_pc_with_extension",
        "original_guids",
    ] {
        let path = fixture(&format!("e57/{name}.e57"));
        let (r, pose) = be57::read_scan(&path, 0).unwrap();
        let out = dir.path().join(format!("{name}.e57"));
        let (staged, _) = be57::stage_e57(
            &out,
            &[be57::OutScan {
                name,
                pose: &pose,
                positions: &r.cloud.positions,
                cloud: &r.cloud,
                source: Some(&r.scan),
            }],
        )
        .unwrap();
        staged.commit().unwrap();
        let (back, _) = be57::read_scan(&out, 0).unwrap();
        assert_eq!(back.scan.values, r.scan.values, "{name}");
        let names = |s: &be57::E57Scan| -> Vec<String> {
            s.pointcloud
                .prototype
                .iter()
                .map(|p| format!("{:?} {:?}", p.name, p.data_type))
                .collect()
        };
        assert_eq!(names(&back.scan), names(&r.scan), "{name}");
        assert_eq!(back.scan.pointcloud.name, r.scan.pointcloud.name);
        assert_eq!(bits(&back.cloud.positions), bits(&r.cloud.positions));
    }
}

#[test]
fn corrupt_or_inconsistent_e57_files_fail_naming_file_and_scan() {
    let dir = tempfile::tempdir().unwrap();
    let set = synth_set(SPHERE, 0.01, 2, 30, 1, "");
    let scans = config_scans(&set.config);
    let clouds: Vec<(&str, beltrami::scanset::Pose, &PlyCloud)> =
        scans.iter().map(|(n, p, c)| (n.as_str(), *p, c)).collect();
    let good = dir.path().join("good.e57");
    be57::write_clouds(&good, &clouds).unwrap();
    let mut data = bytes(&good);
    // A byte in the first scan's binary section (after the 48-byte header).
    data[100] ^= 0x40;
    let bad = dir.path().join("bad.e57");
    std::fs::write(&bad, &data).unwrap();
    let out_path = dir.path().join("out.ply");
    let o = beltrami(&[
        "denoise",
        bad.to_str().unwrap(),
        "-o",
        out_path.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("bad.e57"), "{e}");
    assert!(e.contains("checksum"), "{e}");
    assert!(!out_path.exists());
    // An empty Data3D (libE57Format's empty_pc.e57).
    let config = dir.path().join("empty.yaml");
    std::fs::write(
        &config,
        format!(
            "version: 1\njobs:\n  - name: j\n    e57: {}\n    output: {{ merged: out.ply }}\n",
            fixture("e57/empty_pc.e57").display()
        ),
    )
    .unwrap();
    let o = beltrami(&["run", config.to_str().unwrap(), "--quiet"]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("empty_pc.e57") && e.contains("Data3D 0 ('scan0')") && e.contains("empty"),
        "{e}"
    );
    // Two Data3D, one without a pose.
    let nopose = dir.path().join("nopose.e57");
    {
        use e57::{E57Writer, Record, RecordDataType, RecordName, RecordValue};
        let mut w = E57Writer::from_file(&nopose, "file").unwrap();
        for (k, with_pose) in [true, false].into_iter().enumerate() {
            let proto = [
                RecordName::CartesianX,
                RecordName::CartesianY,
                RecordName::CartesianZ,
            ]
            .map(|name| Record {
                name,
                data_type: RecordDataType::Double {
                    min: None,
                    max: None,
                },
            })
            .to_vec();
            let mut pc = w.add_pointcloud(&format!("pc{k}"), proto).unwrap();
            pc.set_name(Some(format!("station {k}")));
            if with_pose {
                pc.set_transform(Some(e57::Transform::default()));
            }
            for i in 0..20 {
                let v = i as f64;
                pc.add_point(vec![
                    RecordValue::Double(v),
                    RecordValue::Double(v * 0.5),
                    RecordValue::Double(1.0),
                ])
                .unwrap();
            }
            pc.finalize().unwrap();
        }
        w.finalize().unwrap();
    }
    let err = be57::list_scans(&nopose).unwrap_err().to_string();
    assert!(
        err.contains("nopose.e57")
            && err.contains("Data3D 1 ('station_1')")
            && err.contains("no pose"),
        "{err}"
    );
    // A `scans:` selection naming no scan.
    let err = be57::select_scans(&good, &be57::list_scans(&good).unwrap(), &["nine".into()])
        .unwrap_err()
        .to_string();
    assert!(err.contains("good.e57") && err.contains("'nine'"), "{err}");
}

/// Strips of a noisy surface in survey coordinates: `strips` overlapping flight lines.
fn survey_strips(path: &Path, format: u8, strips: u16, per_side: usize, seed: u64) {
    use las::{Builder, Transform, Vector, Writer};
    let mut b = Builder::from((1, 4));
    b.point_format = las::point::Format::new(format).unwrap();
    b.transforms = Vector {
        x: Transform {
            scale: 0.001,
            offset: 512_000.0,
        },
        y: Transform {
            scale: 0.001,
            offset: 5_400_000.0,
        },
        z: Transform {
            scale: 0.001,
            offset: 0.0,
        },
    };
    b.vlrs.push(las::Vlr {
        user_id: "beltrami".into(),
        record_id: 1,
        description: "test".into(),
        data: b"kept as is".to_vec(),
    });
    let header = b.into_header().unwrap();
    let mut w = Writer::from_path(path, header).unwrap();
    let mut rng = beltrami::synthetic::Rng::new(seed);
    let f = las::point::Format::new(format).unwrap();
    for s in 0..strips {
        for i in 0..per_side {
            for j in 0..per_side {
                // A gentle surface, 10 m by 10 m per strip, strips overlapping by half.
                let x = 512_000.0 + s as f64 * 5.0 + i as f64 * 10.0 / per_side as f64;
                let y = 5_400_000.0 + j as f64 * 10.0 / per_side as f64;
                let z = 300.0 + 0.5 * ((x - 512_000.0) * 0.3).sin() + 0.02 * rng.normal();
                let mut p = las::Point {
                    x,
                    y,
                    z,
                    intensity: (i * j) as u16,
                    return_number: 1,
                    number_of_returns: 1,
                    classification: las::point::Classification::Ground,
                    point_source_id: 100 + s,
                    user_data: s as u8,
                    scan_angle: 3.0,
                    ..Default::default()
                };
                if f.has_gps_time {
                    p.gps_time =
                        Some(2e5 + (s as usize * per_side * per_side + i * per_side + j) as f64);
                }
                if f.has_color {
                    p.color = Some(las::Color::new(i as u16, j as u16, s));
                }
                if f.has_nir {
                    p.nir = Some(9);
                }
                w.write_point(p).unwrap();
            }
        }
    }
    w.close().unwrap();
}

/// Every record's bytes, decompressed.
fn records(path: &Path) -> (las::Header, Vec<u8>) {
    let f = blas::read_file(path).unwrap();
    (f.header.clone(), f.points.raw_bytes().to_vec())
}

fn user_vlrs(h: &las::Header) -> Vec<las::Vlr> {
    h.all_vlrs()
        .filter(|v| !las::laz::is_laszip_vlr(v))
        .cloned()
        .collect()
}

#[test]
fn las_to_las_keeps_every_record_scale_offset_and_vlr() {
    let dir = tempfile::tempdir().unwrap();
    let mut inputs: Vec<PathBuf> = Vec::new();
    for format in [1u8, 3, 6, 7, 8] {
        let p = dir.path().join(format!("strips{format}.las"));
        survey_strips(&p, format, 3, 12, u64::from(format));
        inputs.push(p);
    }
    // Written by other implementations (las-rs' test files; PDAL's autzen sample).
    inputs.push(fixture("las/extrabytes.laz"));
    inputs.push(fixture("las/32-1-472-150-76.laz"));
    for input in &inputs {
        for ext in ["las", "laz"] {
            let out = dir.path().join(format!(
                "{}-out.{ext}",
                input.file_stem().unwrap().to_string_lossy()
            ));
            let config = dir.path().join("job.yaml");
            std::fs::write(
                &config,
                format!(
                    "version: 1\nparams: {{ noise_sigma: 0.01, flow: {{ iterations: 0 }}, registration: off }}\njobs:\n  - name: j\n    las: {}\n    output:\n      las: {}\n",
                    input.display(),
                    out.display()
                ),
            )
            .unwrap();
            run_ok(&config);
            let (h0, r0) = records(input);
            let (h1, r1) = records(&out);
            let what = format!("{} -> {}", input.display(), out.display());
            assert_eq!(r0, r1, "{what}");
            assert_eq!(h0.transforms(), h1.transforms(), "{what}");
            assert_eq!(
                h0.point_format().to_u8().unwrap(),
                h1.point_format().to_u8().unwrap()
            );
            assert_eq!(user_vlrs(&h0), user_vlrs(&h1), "{what}");
            assert_eq!(h0.number_of_points(), h1.number_of_points());
            assert_eq!(h0.guid(), h1.guid());
            assert_eq!(h0.system_identifier(), h1.system_identifier());
            assert_eq!(h0.has_crs_vlrs(), h1.has_crs_vlrs());
            assert_eq!(h1.point_format().is_compressed, ext == "laz");
        }
    }
    // The CRS of the foreign LAZ survives (its GeoTIFF keys).
    let (h, _) = records(&fixture("las/32-1-472-150-76.laz"));
    assert!(h.has_crs_vlrs());
    // autzen.las (a 3-point strip, too small for a job) through the library: bit for bit.
    for name in ["las/autzen.las", "las/autzen.laz"] {
        let path = fixture(name);
        let file = Arc::new(blas::read_file(&path).unwrap());
        let scans: Vec<_> = blas::point_source_ids(&file)
            .iter()
            .map(|&(id, _)| blas::scan_cloud(&file, Some(id)).unwrap())
            .collect();
        let outs: Vec<blas::LasOut<'_>> = scans
            .iter()
            .map(|(c, s)| blas::LasOut {
                name: "s",
                positions: &c.positions,
                cloud: c,
                source: s,
            })
            .collect();
        let out = dir.path().join("autzen-out.las");
        blas::stage_las(&out, &outs).unwrap().commit().unwrap();
        assert_eq!(records(&out).1, file.points.raw_bytes());
    }
}

#[test]
fn cli_denoises_strips_moving_only_coordinates() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("strips.laz");
    survey_strips(&input, 3, 3, 14, 9);
    let before = bytes(&input);
    let out = dir.path().join("out.laz");
    let o = beltrami(&[
        "denoise",
        input.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--sigma",
        "0.02",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(bytes(&input), before, "the input is unchanged");
    let (h0, r0) = records(&input);
    let (h1, r1) = records(&out);
    assert_eq!(h0.transforms(), h1.transforms());
    assert_eq!(user_vlrs(&h0), user_vlrs(&h1));
    let len = 34; // point format 3
    assert_eq!(r0.len(), r1.len());
    let mut moved = 0;
    for (a, b) in r0.chunks(len).zip(r1.chunks(len)) {
        assert_eq!(a[12..], b[12..], "fields other than X, Y, Z are kept");
        if a[..12] != b[..12] {
            moved += 1;
        }
    }
    assert!(moved > r0.len() / len / 2, "{moved} points moved");
    // Strips are scans: the merged PLY carries each point's point_source_id.
    let ply = dir.path().join("out.ply");
    let o = beltrami(&[
        "denoise",
        input.to_str().unwrap(),
        "-o",
        ply.to_str().unwrap(),
        "--sigma",
        "0.02",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let merged = read(&ply);
    let ids = merged
        .columns
        .iter()
        .find(|c| c.name == "point_source_id")
        .unwrap();
    let ColumnData::U16(ids) = &ids.data else {
        panic!()
    };
    assert_eq!(ids.iter().filter(|&&i| i == 101).count(), 14 * 14);
    // Survey coordinates come back in the survey frame.
    assert!(merged
        .positions
        .iter()
        .all(|p| (p[0] - 512_010.0).abs() < 20.0));
}

#[test]
fn bad_las_files_fail_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.las");
    survey_strips(&good, 1, 2, 6, 0);
    let mut data = bytes(&good);
    data[0] = b'X'; // the "LASF" signature
    let bad = dir.path().join("bad.las");
    std::fs::write(&bad, &data).unwrap();
    let out = dir.path().join("out.las");
    let o = beltrami(&[
        "denoise",
        bad.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("bad.las") && e.contains("cannot read the LAS/LAZ file"),
        "{e}"
    );
    // Truncated: fewer records than the header declares.
    let cut = dir.path().join("cut.las");
    std::fs::write(&cut, &bytes(&good)[..bytes(&good).len() - 40]).unwrap();
    let err = blas::read_file(&cut).unwrap_err().to_string();
    assert!(err.contains("cut.las"), "{err}");
    assert!(!out.exists());
    // A strip that is not in the file.
    let config = dir.path().join("j.yaml");
    std::fs::write(
        &config,
        "version: 1\njobs:\n  - name: j\n    las: good.las\n    scans: [7]\n    output: { las: out.las }\n",
    )
    .unwrap();
    let o = beltrami(&["check", config.to_str().unwrap()]);
    assert!(!o.status.success());
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), stderr(&o));
    assert!(
        text.contains("good.las") && text.contains("point_source_id 7"),
        "{text}"
    );
}
