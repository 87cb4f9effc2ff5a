//! Writes the bundled format examples with beltrami's own writers:
//! `data/bunny3.e57` (three Stanford bunny scans, one Data3D each with its bun.conf pose)
//! and `data/strips.laz` (three overlapping synthetic flight strips of a noisy terrain in
//! survey coordinates, one point_source_id each). See data/README.md and docs/formats.md.
//!
//! `cargo run --release --example format_examples` (from the repository root).
use std::path::Path;

use beltrami::io::conf::read_conf_file;
use beltrami::io::ply::{read_ply, Column, ColumnData, PlyCloud, ReadOptions, ScalarType};
use beltrami::io::{e57, las};
use beltrami::synthetic::Rng;

fn main() {
    let conf = read_conf_file(Path::new("data/bunny/bun.conf")).expect("data/bunny/bun.conf");
    let mut clouds = Vec::new();
    for name in ["bun000", "bun045", "bun315"] {
        let e = conf
            .entries
            .iter()
            .find(|e| e.file.starts_with(name))
            .expect("scan in bun.conf");
        let cloud = read_ply(
            &Path::new("data/bunny").join(&e.file),
            &ReadOptions::default(),
        )
        .expect("bunny scan");
        clouds.push((name, e.pose, cloud));
    }
    let list: Vec<(&str, _, &PlyCloud)> = clouds.iter().map(|(n, p, c)| (*n, *p, c)).collect();
    e57::write_clouds(Path::new("data/bunny3.e57"), &list).expect("write data/bunny3.e57");

    // Three strips 20 m wide, 10 m apart, of a gently rolling terrain; σ = 2 cm in z.
    let mut rng = Rng::new(14);
    let mut strips = Vec::new();
    for s in 0..3u16 {
        let mut positions = Vec::new();
        let mut intensity = Vec::new();
        let mut gps = Vec::new();
        for i in 0..60 {
            for j in 0..60 {
                let x = 512_000.0 + f64::from(s) * 10.0 + f64::from(i) * 20.0 / 60.0;
                let y = 5_400_000.0 + f64::from(j) * 20.0 / 60.0;
                let (u, v) = (x - 512_000.0, y - 5_400_000.0);
                let z = 312.0 + 0.8 * (u * 0.25).sin() * (v * 0.2).cos() + 0.02 * rng.normal();
                positions.push([x, y, z]);
                intensity.push((200 + 10 * (i % 7) + j % 5) as u16);
                gps.push(3.0e5 + f64::from(s) * 100.0 + f64::from(i * 60 + j) * 1e-3);
            }
        }
        let mut c = PlyCloud::new(positions, ScalarType::F64);
        c.columns.push(Column {
            name: "intensity".into(),
            data: ColumnData::U16(intensity),
        });
        c.columns.push(Column {
            name: "gps_time".into(),
            data: ColumnData::F64(gps),
        });
        strips.push((101 + s, c));
    }
    let list: Vec<(u16, &PlyCloud)> = strips.iter().map(|(id, c)| (*id, c)).collect();
    las::write_strips(Path::new("data/strips.laz"), &list, 0.001).expect("write data/strips.laz");
    println!("wrote data/bunny3.e57 and data/strips.laz");
}
