//! The parsers on hostile input: the fuzz corpus and regression inputs replayed through the
//! fuzz harness (so that CI, on stable Rust without cargo-fuzz, checks what the fuzzer
//! checks), absurd sizes and counts, and round trips of hand-built PLY files.
//!
//! See docs/hardening.md for the fuzz targets and how to run them.

use std::io::{BufReader, Read};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use beltrami::io::conf::{read_conf, ConfError, MAX_CONF_BYTES};
use beltrami::io::config::{load_config, parse_config};
use beltrami::io::ply::{
    read_ply, read_ply_bytes, read_ply_from, ColumnData, Encoding, PayloadPos, PlyCloud, PlyError,
    ReadOptions, ScalarType, MAX_ASCII_LINE, MAX_HEADER_BYTES, MAX_HEADER_LINE,
};
use proptest::prelude::*;

use crate::support::root;

#[path = "../../fuzz/src/lib.rs"]
mod harness;

use harness::Outcome;

const WITH_FACES: ReadOptions = ReadOptions { want_faces: true };
const NO_FACES: ReadOptions = ReadOptions { want_faces: false };

// ---------------------------------------------------------------------------------------
// Corpus and regression replay
// ---------------------------------------------------------------------------------------

/// The files directly in `dir`, sorted; none when it does not exist.
fn files_in(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    files
}

/// Counts of what the parser made of the inputs.
#[derive(Debug, Default)]
struct Tally {
    accepted: usize,
    refused: usize,
    skipped: usize,
}

/// Runs `check` on every file of `files`; fails listing every file on which it panicked.
fn replay(files: &[PathBuf], check: fn(&[u8]) -> Outcome) -> Tally {
    let mut tally = Tally::default();
    let mut failures = Vec::new();
    for f in files {
        let bytes = std::fs::read(f).unwrap();
        match catch_unwind(AssertUnwindSafe(|| check(&bytes))) {
            Ok(Outcome::Accepted) => tally.accepted += 1,
            Ok(Outcome::Refused) => tally.refused += 1,
            Ok(Outcome::Skipped) => tally.skipped += 1,
            Err(panic) => {
                let message = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                failures.push(format!("{}: {message}", f.display()));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} inputs failed:\n{}",
        failures.len(),
        files.len(),
        failures.join("\n")
    );
    tally
}

/// The committed seed corpus and regression inputs of fuzz target `target`.
fn corpus(target: &str) -> Vec<PathBuf> {
    let fuzz = root().join("fuzz");
    let mut files = files_in(&fuzz.join("corpus").join(target));
    files.extend(files_in(&fuzz.join("regressions").join(target)));
    files
}

#[test]
fn ply_corpus_replays_without_panics() {
    let files = corpus("ply");
    assert!(files.len() >= 80, "only {} PLY corpus files", files.len());
    let t = replay(&files, harness::ply);
    eprintln!("ply corpus: {} files, {t:?}", files.len());
    assert!(t.accepted >= 30 && t.refused >= 30, "{t:?}");
}

#[test]
fn config_corpus_replays_without_panics() {
    let files = corpus("config");
    assert!(
        files.len() >= 30,
        "only {} config corpus files",
        files.len()
    );
    let t = replay(&files, harness::config);
    eprintln!("config corpus: {} files, {t:?}", files.len());
    assert!(t.accepted >= 2 && t.refused >= 25, "{t:?}");
}

#[test]
fn conf_corpus_replays_without_panics() {
    let files = corpus("conf");
    assert!(files.len() >= 6, "only {} .conf corpus files", files.len());
    let t = replay(&files, harness::conf);
    eprintln!("conf corpus: {} files, {t:?}", files.len());
    assert!(t.accepted >= 2 && t.refused >= 4, "{t:?}");
}

/// The repository's own inputs too, whether or not the corpus was regenerated since they
/// changed: PLY fixtures and the bundled bunny scans, every config, every `.conf`.
#[test]
fn repository_inputs_replay_without_panics() {
    let mut plys = files_in(&root().join("tests/fixtures/ply"));
    plys.retain(|p| p.extension().is_some_and(|e| e != "md"));
    let bunny: Vec<PathBuf> = files_in(&root().join("data/bunny"))
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "ply"))
        .collect();
    assert!(bunny.len() >= 10, "{bunny:?}");
    plys.extend(bunny);
    let t = replay(&plys, harness::ply);
    assert!(t.accepted >= 14, "{t:?}");

    let mut configs = files_in(&root().join("configs"));
    configs.extend(files_in(&root().join("tests/fixtures/configs/invalid")));
    configs.retain(|p| p.extension().is_some_and(|e| e == "yaml"));
    let t = replay(&configs, harness::config);
    assert!(t.refused >= 20, "{t:?}");

    let t = replay(&[root().join("data/bunny/bun.conf")], harness::conf);
    assert_eq!(t.accepted, 1);
}

/// The harness sorts inputs into accepted, refused and skipped, and reads under the names
/// its checks look for in messages.
#[test]
fn harness_sorts_inputs_into_outcomes() {
    let err = read_ply_bytes(b"junk", Path::new(harness::PLY_SOURCE), &NO_FACES).unwrap_err();
    assert!(err.to_string().contains(harness::PLY_SOURCE));
    assert_eq!(harness::ply(b"junk"), Outcome::Refused);
    assert_eq!(harness::config(b"\xff\xfe"), Outcome::Skipped);
    assert_eq!(harness::conf(b"\xff"), Outcome::Skipped);
    assert_eq!(
        harness::conf(b"bmesh a.ply 0 0 0 0 0 0 1\n"),
        Outcome::Accepted
    );
    assert_eq!(harness::conf(b"bmesh a.ply 0 0 0\n"), Outcome::Refused);
    let bad = harness::CONFIG_PATH;
    assert!(parse_config("version: 2\n", Path::new(bad))
        .unwrap_err()
        .to_string()
        .starts_with(bad));
}

// ----- inputs found by fuzzing (fuzz/regressions/<target>/) ------------------------------

fn regression(target: &str, name: &str) -> Vec<u8> {
    std::fs::read(root().join("fuzz/regressions").join(target).join(name)).unwrap()
}

/// `float x`, `double y`, `float z`: the cloud was read with position_type F32, so writing
/// it back rounded y to f32.
#[test]
fn regression_mixed_float_double_round_trip() {
    let bytes = regression("ply", "mixed-float-double-round-trip");
    assert_eq!(harness::ply(&bytes), Outcome::Accepted);
    let cloud = read_ply_bytes(&bytes, Path::new("mixed.ply"), &NO_FACES).unwrap();
    assert_eq!(cloud.position_type, ScalarType::F64);
    // y of the first vertex is a double that no f32 holds.
    let y = cloud.positions[0][1];
    assert_ne!(f64::from(y as f32).to_bits(), y.to_bits(), "{y:e}");
}

/// A lone CR is a line break in YAML: the error's line number counts it.
#[test]
fn regression_lone_cr_line_breaks() {
    let bytes = regression("config", "lone-cr-line-breaks.yaml");
    assert_eq!(harness::config(&bytes), Outcome::Refused);
    let text = std::str::from_utf8(&bytes).unwrap();
    let err = parse_config(text, Path::new("cr.yaml")).unwrap_err();
    let p = &err.problems()[0];
    assert!(p.line.unwrap() > text.lines().count(), "{err}");
}

/// A value quoted in a problem had its newlines written out raw, which split the problem
/// over several lines of the report.
#[test]
fn regression_newlines_in_quoted_value() {
    let bytes = regression("config", "newlines-in-quoted-value.yaml");
    assert_eq!(harness::config(&bytes), Outcome::Refused);
    // A YAML document that is one string with a newline, a tab and an escape sequence.
    let err = parse_config("\"a\\nb\\tc\\e[31m\"\n", Path::new("q.yaml")).unwrap_err();
    let rendered = err.to_string();
    assert_eq!(rendered.lines().count(), 1, "{rendered}");
    assert!(
        rendered.contains("got the string `a\\nb\\tc\\u{1b}[31m`"),
        "{rendered}"
    );
    assert!(!rendered.contains('\u{1b}'), "{rendered:?}");
}

// ---------------------------------------------------------------------------------------
// Absurd counts and sizes
// ---------------------------------------------------------------------------------------

const ENCODINGS: [Encoding; 3] = [
    Encoding::Ascii,
    Encoding::BinaryLittleEndian,
    Encoding::BinaryBigEndian,
];

fn header(enc: Encoding, body: &str) -> Vec<u8> {
    format!("ply\nformat {enc} 1.0\n{body}end_header\n").into_bytes()
}

const XYZ: &str = "property float x\nproperty float y\nproperty float z\n";

/// One record of floats in the given encoding.
fn floats(enc: Encoding, v: &[f32]) -> Vec<u8> {
    match enc {
        Encoding::Ascii => {
            let t: Vec<String> = v.iter().map(|x| x.to_string()).collect();
            format!("{}\n", t.join(" ")).into_bytes()
        }
        Encoding::BinaryLittleEndian => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        Encoding::BinaryBigEndian => v.iter().flat_map(|x| x.to_be_bytes()).collect(),
    }
}

/// A uint list of declared length `n` followed by `items` ints, in the given encoding.
fn uint_list(enc: Encoding, n: u32, items: &[i32]) -> Vec<u8> {
    match enc {
        Encoding::Ascii => {
            let mut t = vec![n.to_string()];
            t.extend(items.iter().map(|i| i.to_string()));
            format!("{}\n", t.join(" ")).into_bytes()
        }
        Encoding::BinaryLittleEndian => n
            .to_le_bytes()
            .into_iter()
            .chain(items.iter().flat_map(|i| i.to_le_bytes()))
            .collect(),
        Encoding::BinaryBigEndian => n
            .to_be_bytes()
            .into_iter()
            .chain(items.iter().flat_map(|i| i.to_be_bytes()))
            .collect(),
    }
}

/// Reads `bytes` from a file called `name` (known size), from memory (known size) and as a
/// stream (unknown size); the file and in-memory reads must agree.
fn read_three(
    dir: &Path,
    name: &str,
    bytes: &[u8],
    opts: &ReadOptions,
) -> [Result<PlyCloud, PlyError>; 2] {
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    let file = read_ply(&path, opts);
    let memory = read_ply_bytes(bytes, &path, opts);
    assert_eq!(format!("{file:?}"), format!("{memory:?}"));
    let stream = read_ply_from(std::io::Cursor::new(bytes), &path, opts);
    [file, stream]
}

fn err(r: Result<PlyCloud, PlyError>) -> (PlyError, String) {
    let e = r.expect_err("expected an error");
    let s = e.to_string();
    (e, s)
}

/// Headers claiming 10^12 vertices: with the size known, refused from the header alone;
/// as a stream, refused where the data runs out, having allocated only for what was read.
fn trillion_vertices(dir: &Path) {
    for enc in ENCODINGS {
        let mut bytes = header(enc, &format!("element vertex 1000000000000\n{XYZ}"));
        bytes.extend(floats(enc, &[1.0, 2.0, 3.0]));
        bytes.extend(floats(enc, &[4.0, 5.0, 6.0]));
        let name = format!("trillion-{enc}.ply");
        let [file, stream] = read_three(dir, &name, &bytes, &NO_FACES);
        let (e, s) = err(file);
        assert!(
            matches!(&e, PlyError::CountExceedsFile { element, count: 1_000_000_000_000, .. } if element == "vertex"),
            "{e:?}"
        );
        assert!(
            s.contains(&name)
                && s.contains("element 'vertex' declares 1000000000000 records")
                && s.contains("bytes follow the header"),
            "{s}"
        );
        let (e, s) = err(stream);
        let at = match enc {
            Encoding::Ascii => PayloadPos::Line(10),
            _ => PayloadPos::Record(2),
        };
        assert!(
            matches!(&e, PlyError::Payload { element, at: a, .. } if element == "vertex" && *a == at),
            "{e:?}"
        );
        assert!(
            s.contains(&name) && s.contains("end of file") && s.contains("1000000000000"),
            "{s}"
        );
    }
}

/// A `uint` list claiming 4·10^9 entries, with 3 present: in a face element that is read,
/// one that is skipped, a vertex list property (dropped) and a `range_grid` element.
fn four_billion_list(dir: &Path) {
    for enc in ENCODINGS {
        let binary = enc != Encoding::Ascii;
        let verts: Vec<u8> = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
            .iter()
            .flat_map(|v| floats(enc, v))
            .collect();
        let list = uint_list(enc, 4_000_000_000, &[0, 1, 2]);

        // Faces.
        let mut bytes = header(
            enc,
            &format!(
                "element vertex 3\n{XYZ}element face 1\nproperty list uint int vertex_indices\n"
            ),
        );
        bytes.extend(&verts);
        bytes.extend(&list);
        let name = format!("list4e9-face-{enc}.ply");
        for (opts, read) in [(WITH_FACES, true), (NO_FACES, false)] {
            for r in read_three(dir, &name, &bytes, &opts) {
                if !read && !binary {
                    // Skipped ASCII lines are only counted, not parsed.
                    let c = r.unwrap();
                    assert!(c.ignored.contains(&"face: 1 elements".to_string()));
                    continue;
                }
                let (e, s) = err(r);
                let at = if binary {
                    PayloadPos::Record(0)
                } else {
                    PayloadPos::Line(13)
                };
                assert!(
                    matches!(&e, PlyError::Payload { element, at: a, property: Some(p), .. }
                        if element == "face" && *a == at && p == "vertex_indices"),
                    "{e:?}"
                );
                assert!(s.contains(&name), "{s}");
                if binary {
                    assert!(
                        s.contains(
                            "the list declares 4000000000 entries, but the file ends after 3"
                        ),
                        "{s}"
                    );
                } else {
                    assert!(
                        s.contains("list declares 4000000000 entries, but the line has only 3"),
                        "{s}"
                    );
                }
            }
        }

        // A vertex list property (dropped after reading) followed by a scalar.
        let mut bytes = header(
            enc,
            &format!("element vertex 1\n{XYZ}property list uint int samples\nproperty uchar q\n"),
        );
        bytes.extend(floats(enc, &[1.0, 2.0, 3.0]));
        if binary {
            bytes.extend(&list);
            bytes.push(7);
        } else {
            bytes.pop(); // the newline after z
            bytes.push(b' ');
            let mut l = list.clone();
            l.pop();
            bytes.extend(l);
            bytes.extend(b" 7\n");
        }
        let name = format!("list4e9-vertex-{enc}.ply");
        for r in read_three(dir, &name, &bytes, &NO_FACES) {
            let (e, s) = err(r);
            assert!(
                matches!(&e, PlyError::Payload { element, property: Some(p), .. }
                    if element == "vertex" && p == "samples"),
                "{e:?}"
            );
            assert!(s.contains(&name) && s.contains("4000000000"), "{s}");
        }

        // A skipped range_grid element.
        let mut bytes = header(
            enc,
            &format!(
                "element vertex 3\n{XYZ}element range_grid 2\nproperty list uint int vertex_indices\n"
            ),
        );
        bytes.extend(&verts);
        bytes.extend(&list);
        let name = format!("list4e9-grid-{enc}.ply");
        for r in read_three(dir, &name, &bytes, &NO_FACES) {
            let (e, s) = err(r);
            assert!(
                matches!(&e, PlyError::Payload { element, .. } if element == "range_grid"),
                "{e:?}"
            );
            assert!(s.contains(&name) && s.contains("end of file"), "{s}");
            if binary {
                assert!(s.contains("4000000000 entries"), "{s}");
            } else {
                // The lines are only counted: the second record is missing.
                assert!(
                    s.contains("declares 2 'range_grid' records, but only 1"),
                    "{s}"
                );
            }
        }
    }
}

/// Element counts at and past the 64-bit limit.
fn extreme_element_counts(dir: &Path) {
    let bytes = header(
        Encoding::BinaryLittleEndian,
        &format!("element vertex 18446744073709551615\n{XYZ}"),
    );
    let [file, stream] = read_three(dir, "u64max.ply", &bytes, &NO_FACES);
    let (_, s) = err(file);
    assert!(
        s.contains("u64max.ply") && s.contains("18446744073709551615"),
        "{s}"
    );
    let (_, s) = err(stream);
    assert!(s.contains("end of file"), "{s}");
    let bytes = header(
        Encoding::Ascii,
        &format!("element vertex 18446744073709551616\n{XYZ}"),
    );
    for r in read_three(dir, "past-u64.ply", &bytes, &NO_FACES) {
        let (e, s) = err(r);
        assert!(matches!(e, PlyError::Header { line: 3, .. }), "{e:?}");
        assert!(
            s.contains("past-u64.ply") && s.contains("expected a non-negative integer"),
            "{s}"
        );
    }
}

fn absurd_count_checks() {
    let dir = tempfile::tempdir().unwrap();
    trillion_vertices(dir.path());
    four_billion_list(dir.path());
    extreme_element_counts(dir.path());
}

/// Set in the child process of [`absurd_counts_allocate_nothing_absurd`].
const LIMITED_CHILD: &str = "BELTRAMI_TEST_ADDRESS_SPACE_LIMITED";

/// Headers and lists claiming absurd counts give clear errors; run again in a child process
/// limited to 2 GiB of address space (Linux), where reserving memory for 10^12 vertices or
/// a 4·10^9-entry list (16 GB of `int`s) would abort the process.
#[test]
fn absurd_counts_allocate_nothing_absurd() {
    absurd_count_checks();
    if std::env::var_os(LIMITED_CHILD).is_some() || !cfg!(target_os = "linux") {
        return;
    }
    let exe = std::env::current_exe().unwrap();
    let out = std::process::Command::new("sh")
        .arg("-c")
        .arg("ulimit -v 2097152 && exec \"$0\" \"$@\"")
        .arg(&exe)
        .args([
            "--exact",
            "parsers::absurd_counts_allocate_nothing_absurd",
            "--test-threads=1",
        ])
        .env(LIMITED_CHILD, "1")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("1 passed"),
        "child under `ulimit -v 2097152` failed ({}):\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A reader that serves `prefix` and then `pattern` over and over, forever, counting bytes.
struct Endless {
    prefix: Vec<u8>,
    pattern: Vec<u8>,
    served: u64,
}

impl Endless {
    fn new(prefix: &[u8], pattern: &[u8]) -> Endless {
        Endless {
            prefix: prefix.to_vec(),
            pattern: pattern.to_vec(),
            served: 0,
        }
    }
}

impl Read for Endless {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        let p = self.prefix.len() as u64;
        for (k, b) in out.iter_mut().enumerate() {
            let i = self.served + k as u64;
            *b = if i < p {
                self.prefix[i as usize]
            } else {
                self.pattern[((i - p) % self.pattern.len() as u64) as usize]
            };
        }
        self.served += out.len() as u64;
        Ok(out.len())
    }
}

const BUF: u64 = 8192;

fn read_endless(e: &mut Endless, opts: &ReadOptions) -> (PlyError, String) {
    let r = read_ply_from(
        BufReader::with_capacity(BUF as usize, e),
        Path::new("endless.ply"),
        opts,
    );
    err(r)
}

/// A header line that never ends (a 1 GB line, or no newline at all) is refused after
/// MAX_HEADER_LINE + 1 bytes of it.
#[test]
fn endless_header_line_is_refused_after_the_limit() {
    let prefix = b"ply\nformat ascii 1.0\ncomment ";
    let mut e = Endless::new(prefix, b"a");
    let (err, s) = read_endless(&mut e, &NO_FACES);
    assert!(matches!(err, PlyError::Header { line: 3, .. }), "{err:?}");
    assert!(
        s.contains("endless.ply") && s.contains("header line longer than 65536 bytes"),
        "{s}"
    );
    assert!(
        e.served <= (prefix.len() + MAX_HEADER_LINE) as u64 + BUF,
        "read {} bytes",
        e.served
    );
}

/// A header of short lines that never reaches `end_header` is refused after
/// MAX_HEADER_BYTES.
#[test]
fn endless_header_is_refused_after_the_limit() {
    let mut e = Endless::new(b"ply\nformat ascii 1.0\n", b"comment x\n");
    let (err, s) = read_endless(&mut e, &NO_FACES);
    assert!(matches!(err, PlyError::Header { .. }), "{err:?}");
    assert!(
        s.contains("endless.ply") && s.contains("header larger than 16777216 bytes"),
        "{s}"
    );
    assert!(
        e.served <= MAX_HEADER_BYTES + 2 * BUF,
        "read {} bytes",
        e.served
    );
}

/// An ASCII record line that never ends is refused after MAX_ASCII_LINE bytes, in an
/// element that is read and in one that is skipped.
#[test]
fn endless_payload_line_is_refused_after_the_limit() {
    let head = |body: &str| header(Encoding::Ascii, body);
    for (prefix, element, line) in [
        (head(&format!("element vertex 2\n{XYZ}")), "vertex", 8),
        (
            head(&format!("element vertex 1\n{XYZ}element range_grid 1\nproperty list uchar int vertex_indices\n")),
            "range_grid",
            11,
        ),
    ] {
        let mut prefix = prefix;
        if element == "range_grid" {
            prefix.extend(b"1 2 3\n");
        }
        let mut e = Endless::new(&prefix, b"1 ");
        let (err, s) = read_endless(&mut e, &NO_FACES);
        assert!(
            matches!(&err, PlyError::Payload { element: el, at: PayloadPos::Line(l), .. } if el == element && *l == line),
            "{err:?}"
        );
        assert!(
            s.contains("endless.ply") && s.contains("line longer than 16777216 bytes"),
            "{s}"
        );
        assert!(
            e.served <= (prefix.len() + MAX_ASCII_LINE) as u64 + 2 * BUF,
            "read {} bytes",
            e.served
        );
    }
}

/// A real 1 GiB file (sparse: it takes no disk space) whose header line is NUL bytes to the
/// end: refused from the first 64 KiB, naming the file and the line.
#[test]
fn one_gib_header_line_in_a_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("gigabyte.ply");
    std::fs::write(&path, b"ply\nformat binary_little_endian 1.0\ncomment ").unwrap();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&path)
        .unwrap()
        .set_len(1 << 30)
        .unwrap();
    let (e, s) = err(read_ply(&path, &NO_FACES));
    assert!(matches!(e, PlyError::Header { line: 3, .. }), "{e:?}");
    assert!(
        s.contains("gigabyte.ply") && s.contains("header line longer than"),
        "{s}"
    );
    // The same with a valid header and a 1 GiB ASCII record line.
    let head = header(Encoding::Ascii, &format!("element vertex 1\n{XYZ}"));
    std::fs::write(&path, &head).unwrap();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&path)
        .unwrap()
        .set_len(1 << 30)
        .unwrap();
    let (e, s) = err(read_ply(&path, &NO_FACES));
    assert!(
        matches!(&e, PlyError::Payload { element, at: PayloadPos::Line(8), .. } if element == "vertex"),
        "{e:?}"
    );
    assert!(
        s.contains("gigabyte.ply") && s.contains("line longer than"),
        "{s}"
    );
}

/// Header lines of exactly MAX_HEADER_LINE bytes (newline not counted) are accepted; one
/// byte more is refused, with the file and the line.
#[test]
fn header_line_just_over_the_limit() {
    let head = "ply\nformat ascii 1.0\n";
    let rest = format!("element vertex 1\n{XYZ}end_header\n1 2 3\n");
    for (len, ok) in [(MAX_HEADER_LINE, true), (MAX_HEADER_LINE + 1, false)] {
        let comment = format!("comment {}", "c".repeat(len - "comment ".len()));
        assert_eq!(comment.len(), len);
        let text = format!("{head}{comment}\n{rest}");
        for r in [
            read_ply_bytes(text.as_bytes(), Path::new("limit.ply"), &NO_FACES),
            read_ply_from(text.as_bytes(), Path::new("limit.ply"), &NO_FACES),
        ] {
            if ok {
                assert_eq!(r.unwrap().positions, vec![[1.0, 2.0, 3.0]]);
            } else {
                let (e, s) = err(r);
                assert!(matches!(e, PlyError::Header { line: 3, .. }), "{e:?}");
                assert!(
                    s.contains("limit.ply: invalid PLY header at line 3: header line longer than 65536 bytes"),
                    "{s}"
                );
            }
        }
    }
}

/// Many elements or properties in one header are checked for repeats (in linear time).
#[test]
fn header_with_many_elements_is_read() {
    let mut body = format!("element vertex 0\n{XYZ}");
    for i in 0..200_000 {
        body.push_str(&format!("element e{i} 0\n"));
    }
    for i in 0..100_000 {
        body.push_str(&format!("property uchar p{i}\n"));
    }
    let bytes = header(Encoding::BinaryLittleEndian, &body);
    // With the repeat checks quadratic this took 177 s on the 2-core development machine;
    // linear, about 1 s (release, string building included). No time is asserted here
    // (speed belongs to benchmarks); a quadratic regression shows as a slow test run.
    let c = read_ply_bytes(&bytes, Path::new("many.ply"), &NO_FACES).unwrap();
    assert!(c.positions.is_empty());
    let mut dup = body.clone();
    dup.push_str("element e7 0\n");
    let (_, s) = err(read_ply_bytes(
        &header(Encoding::Ascii, &dup),
        Path::new("many.ply"),
        &NO_FACES,
    ));
    assert!(s.contains("element 'e7' declared twice"), "{s}");
}

// ---------------------------------------------------------------------------------------
// Round trips of hand-built files: every encoding, every scalar type under both names,
// lists
// ---------------------------------------------------------------------------------------

const CANONICAL: [&str; 8] = [
    "char", "uchar", "short", "ushort", "int", "uint", "float", "double",
];
const ALIASES: [&str; 8] = [
    "int8", "uint8", "int16", "uint16", "int32", "uint32", "float32", "float64",
];

fn type_name(t: ScalarType, alias: bool) -> &'static str {
    let k = ScalarType::ALL.iter().position(|&u| u == t).unwrap();
    if alias {
        ALIASES[k]
    } else {
        CANONICAL[k]
    }
}

/// A value of type `t` as raw bits (the low `t.size()` bytes).
fn bits_strategy(t: ScalarType) -> BoxedStrategy<u64> {
    let mask = if t.size() == 8 {
        u64::MAX
    } else {
        (1u64 << (8 * t.size())) - 1
    };
    match t {
        ScalarType::F32 => prop_oneof![
            3 => any::<u32>().prop_map(u64::from),
            1 => prop::sample::select(vec![
                0.0f32, -0.0, 1.0, 0.1, f32::MAX, f32::MIN_POSITIVE, 1e-45, f32::NAN,
                f32::INFINITY, f32::NEG_INFINITY, 16777217.0, 3.4e-39,
            ]).prop_map(|v| u64::from(v.to_bits())),
            1 => (-1e4f32..1e4).prop_map(|v| u64::from(v.to_bits())),
        ]
        .boxed(),
        ScalarType::F64 => prop_oneof![
            3 => any::<u64>(),
            1 => prop::sample::select(vec![
                0.0f64, -0.0, 1.0, 0.1, f64::MAX, f64::MIN_POSITIVE, 5e-324, f64::NAN,
                f64::INFINITY, f64::NEG_INFINITY, 1e16, 1e-5, 9007199254740993.0,
            ]).prop_map(f64::to_bits),
            1 => (-1e4f64..1e4).prop_map(f64::to_bits),
        ]
        .boxed(),
        _ => prop_oneof![
            3 => any::<u64>().prop_map(move |b| b & mask),
            1 => prop::sample::select(vec![0u64, 1, mask, mask >> 1, (mask >> 1) + 1]),
        ]
        .boxed(),
    }
}

/// One value, rendered for an ASCII file; `exp` picks Rust's exponent form for floats.
fn ascii_value(t: ScalarType, bits: u64, exp: bool) -> String {
    match t {
        ScalarType::I8 => (bits as u8 as i8).to_string(),
        ScalarType::U8 => (bits as u8).to_string(),
        ScalarType::I16 => (bits as u16 as i16).to_string(),
        ScalarType::U16 => (bits as u16).to_string(),
        ScalarType::I32 => (bits as u32 as i32).to_string(),
        ScalarType::U32 => (bits as u32).to_string(),
        ScalarType::F32 => {
            let v = f32::from_bits(bits as u32);
            if exp {
                format!("{v:e}")
            } else {
                format!("{v}")
            }
        }
        ScalarType::F64 => {
            let v = f64::from_bits(bits);
            if exp {
                format!("{v:e}")
            } else {
                format!("{v}")
            }
        }
    }
}

fn binary_value(t: ScalarType, bits: u64, big: bool, out: &mut Vec<u8>) {
    let le = bits.to_le_bytes();
    let n = t.size();
    if big {
        out.extend(le[..n].iter().rev());
    } else {
        out.extend(&le[..n]);
    }
}

/// A property of a hand-built vertex element.
#[derive(Debug, Clone)]
enum Prop {
    /// A scalar: name, type, whether written under its alias, one value per vertex.
    Scalar(String, ScalarType, bool, Vec<u64>),
    /// A list: name, count type, item type, one list per vertex.
    List(String, ScalarType, ScalarType, Vec<Vec<u64>>),
}

const INT_TYPES: [ScalarType; 6] = [
    ScalarType::I8,
    ScalarType::U8,
    ScalarType::I16,
    ScalarType::U16,
    ScalarType::I32,
    ScalarType::U32,
];

#[derive(Debug, Clone)]
struct Spec {
    enc: Encoding,
    n: usize,
    /// Vertex properties in file order (x, y, z among them).
    props: Vec<Prop>,
    /// Face element: count type, item type, polygons; before or after the vertices.
    faces: Option<(ScalarType, ScalarType, Vec<Vec<u64>>, bool)>,
    /// ASCII layout: separators of tokens ("`\t`", runs of spaces), CRLF line ends, and
    /// exponent form for floats.
    sep: &'static str,
    crlf: bool,
    exp: bool,
}

fn spec_strategy() -> impl Strategy<Value = Spec> {
    let types = prop::sample::select(ScalarType::ALL.to_vec());
    let ints = prop::sample::select(INT_TYPES.to_vec());
    let floats = prop::sample::select(vec![ScalarType::F32, ScalarType::F64]);
    (
        0usize..3,
        0usize..12,
        prop::collection::vec((floats, any::<bool>()), 3),
        prop::collection::vec((types.clone(), any::<bool>()), 0..10),
        prop::option::of((ints.clone(), types)),
        prop::option::of((ints.clone(), ints, any::<bool>())),
        (
            prop::sample::select(vec![" ", "  ", "\t", " \t "]),
            any::<bool>(),
            any::<bool>(),
        ),
    )
        .prop_flat_map(|(e, n, xyz, cols, list, faces, (sep, crlf, exp))| {
            let mut props: Vec<BoxedStrategy<Prop>> = Vec::new();
            for (axis, (t, alias)) in ["x", "y", "z"].into_iter().zip(xyz) {
                props.push(
                    prop::collection::vec(bits_strategy(t), n)
                        .prop_map(move |v| Prop::Scalar(axis.to_string(), t, alias, v))
                        .boxed(),
                );
            }
            for (k, (t, alias)) in cols.into_iter().enumerate() {
                props.push(
                    prop::collection::vec(bits_strategy(t), n)
                        .prop_map(move |v| Prop::Scalar(format!("c{k}_{t}"), t, alias, v))
                        .boxed(),
                );
            }
            if let Some((c, t)) = list {
                props.push(
                    prop::collection::vec(prop::collection::vec(bits_strategy(t), 0..5), n)
                        .prop_map(move |l| Prop::List("samples".to_string(), c, t, l))
                        .boxed(),
                );
            }
            let faces = match (faces, n) {
                (Some((c, t, first)), n) if n > 0 => {
                    prop::collection::vec(prop::collection::vec(0..n as u64, 0..7), 0..6)
                        .prop_map(move |p| Some((c, t, p, first)))
                        .boxed()
                }
                _ => Just(None).boxed(),
            };
            (
                Just(e),
                Just(n),
                props.prop_shuffle(),
                faces,
                Just((sep, crlf, exp)),
            )
        })
        .prop_map(|(e, n, props, faces, (sep, crlf, exp))| Spec {
            enc: ENCODINGS[e],
            n,
            props,
            faces,
            sep,
            crlf,
            exp,
        })
}

/// The file the spec describes.
fn build(spec: &Spec) -> Vec<u8> {
    let nl = if spec.crlf && spec.enc == Encoding::Ascii {
        "\r\n"
    } else {
        "\n"
    };
    let mut h = format!("ply{nl}format {} 1.0{nl}comment hand-built{nl}", spec.enc);
    let vertex_header = |h: &mut String| {
        h.push_str(&format!("element vertex {}{nl}", spec.n));
        for p in &spec.props {
            match p {
                Prop::Scalar(name, t, alias, _) => {
                    h.push_str(&format!("property {} {name}{nl}", type_name(*t, *alias)));
                }
                Prop::List(name, c, t, _) => h.push_str(&format!(
                    "property list {} {} {name}{nl}",
                    type_name(*c, false),
                    type_name(*t, true)
                )),
            }
        }
    };
    let face_header = |h: &mut String, c: ScalarType, t: ScalarType, count: usize| {
        h.push_str(&format!(
            "element face {count}{nl}property list {} {} vertex_indices{nl}",
            type_name(c, true),
            type_name(t, false)
        ));
    };
    let faces_first = spec.faces.as_ref().is_some_and(|f| f.3);
    if let Some((c, t, polys, true)) = &spec.faces {
        face_header(&mut h, *c, *t, polys.len());
    }
    vertex_header(&mut h);
    if let Some((c, t, polys, false)) = &spec.faces {
        face_header(&mut h, *c, *t, polys.len());
    }
    h.push_str(&format!("end_header{nl}"));
    let mut out = h.into_bytes();

    let big = spec.enc == Encoding::BinaryBigEndian;
    let ascii = spec.enc == Encoding::Ascii;
    let mut face_bytes = Vec::new();
    if let Some((c, t, polys, _)) = &spec.faces {
        for p in polys {
            if ascii {
                let mut toks = vec![p.len().to_string()];
                toks.extend(p.iter().map(|&v| ascii_value(*t, v, false)));
                face_bytes.extend(format!("{}{nl}", toks.join(spec.sep)).into_bytes());
            } else {
                binary_value(*c, p.len() as u64, big, &mut face_bytes);
                for &v in p {
                    binary_value(*t, v, big, &mut face_bytes);
                }
            }
        }
    }
    let mut vertex_bytes = Vec::new();
    for i in 0..spec.n {
        let mut toks: Vec<String> = Vec::new();
        for p in &spec.props {
            match p {
                Prop::Scalar(_, t, _, v) => {
                    if ascii {
                        toks.push(ascii_value(*t, v[i], spec.exp));
                    } else {
                        binary_value(*t, v[i], big, &mut vertex_bytes);
                    }
                }
                Prop::List(_, c, t, lists) => {
                    let l = &lists[i];
                    if ascii {
                        toks.push(l.len().to_string());
                        toks.extend(l.iter().map(|&v| ascii_value(*t, v, spec.exp)));
                    } else {
                        binary_value(*c, l.len() as u64, big, &mut vertex_bytes);
                        for &v in l {
                            binary_value(*t, v, big, &mut vertex_bytes);
                        }
                    }
                }
            }
        }
        if ascii {
            vertex_bytes.extend(format!("{}{nl}", toks.join(spec.sep)).into_bytes());
        }
    }
    if faces_first {
        out.extend(face_bytes);
        out.extend(vertex_bytes);
    } else {
        out.extend(vertex_bytes);
        out.extend(face_bytes);
    }
    out
}

fn column_data(t: ScalarType, bits: &[u64]) -> ColumnData {
    match t {
        ScalarType::I8 => ColumnData::I8(bits.iter().map(|&b| b as u8 as i8).collect()),
        ScalarType::U8 => ColumnData::U8(bits.iter().map(|&b| b as u8).collect()),
        ScalarType::I16 => ColumnData::I16(bits.iter().map(|&b| b as u16 as i16).collect()),
        ScalarType::U16 => ColumnData::U16(bits.iter().map(|&b| b as u16).collect()),
        ScalarType::I32 => ColumnData::I32(bits.iter().map(|&b| b as u32 as i32).collect()),
        ScalarType::U32 => ColumnData::U32(bits.iter().map(|&b| b as u32).collect()),
        ScalarType::F32 => {
            ColumnData::F32(bits.iter().map(|&b| f32::from_bits(b as u32)).collect())
        }
        ScalarType::F64 => ColumnData::F64(bits.iter().map(|&b| f64::from_bits(b)).collect()),
    }
}

/// Bit-for-bit equality; with `any_nan`, any NaN matches any NaN (ASCII `nan` keeps
/// neither sign nor payload).
fn same(a: f64, b: f64, any_nan: bool) -> bool {
    a.to_bits() == b.to_bits() || (any_nan && a.is_nan() && b.is_nan())
}

fn check_spec(spec: &Spec) {
    let bytes = build(spec);
    let any_nan = spec.enc == Encoding::Ascii;
    for opts in [WITH_FACES, NO_FACES] {
        let sized = read_ply_bytes(&bytes, Path::new("hand.ply"), &opts);
        let stream = read_ply_from(&bytes[..], Path::new("hand.ply"), &opts);
        for r in [sized, stream] {
            let c = r.unwrap_or_else(|e| panic!("{e}\n{}", String::from_utf8_lossy(&bytes)));
            assert_eq!(c.encoding, spec.enc);
            assert_eq!(c.positions.len(), spec.n);
            let mut want_type = ScalarType::F32;
            let mut columns = Vec::new();
            for p in &spec.props {
                match p {
                    Prop::Scalar(name, t, _, v) => match name.as_str() {
                        axis @ ("x" | "y" | "z") => {
                            let k = (axis.as_bytes()[0] - b'x') as usize;
                            if *t == ScalarType::F64 {
                                want_type = ScalarType::F64;
                            }
                            for (i, &b) in v.iter().enumerate() {
                                let want = if *t == ScalarType::F32 {
                                    f64::from(f32::from_bits(b as u32))
                                } else {
                                    f64::from_bits(b)
                                };
                                let got = c.positions[i][k];
                                assert!(
                                    same(got, want, any_nan),
                                    "{axis}[{i}]: {got:e} vs {want:e}"
                                );
                            }
                        }
                        _ => columns.push((name.clone(), column_data(*t, v))),
                    },
                    Prop::List(name, ..) => {
                        let note = format!("vertex: list property '{name}' dropped");
                        assert!(c.ignored.contains(&note), "{:?}", c.ignored);
                    }
                }
            }
            assert_eq!(c.position_type, want_type);
            assert_eq!(c.columns.len(), columns.len());
            for (got, (name, want)) in c.columns.iter().zip(&columns) {
                assert_eq!(&got.name, name);
                let ok = match (&got.data, want) {
                    (ColumnData::F32(a), ColumnData::F32(b)) => a.iter().zip(b).all(|(&x, &y)| {
                        x.to_bits() == y.to_bits() || (any_nan && x.is_nan() && y.is_nan())
                    }),
                    (ColumnData::F64(a), ColumnData::F64(b)) => {
                        a.iter().zip(b).all(|(&x, &y)| same(x, y, any_nan))
                    }
                    (a, b) => a == b,
                };
                assert!(ok, "column {name}: {:?} vs {want:?}", got.data);
            }
            match (&spec.faces, opts.want_faces) {
                (Some((_, _, polys, _)), true) => {
                    let mut tris = Vec::new();
                    for p in polys.iter().filter(|p| p.len() >= 3) {
                        for k in 1..p.len() - 1 {
                            tris.push([p[0] as u32, p[k] as u32, p[k + 1] as u32]);
                        }
                    }
                    assert_eq!(c.faces.as_ref(), Some(&tris));
                }
                _ => assert_eq!(c.faces, None),
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    /// Hand-built files in every encoding, with every scalar type under its canonical name
    /// and its alias, float and double coordinates mixed, vertex list properties and faces
    /// with every integer count and index type: read back bit for bit (ASCII: any NaN for
    /// a NaN).
    #[test]
    fn hand_built_files_read_back_exactly(spec in spec_strategy()) {
        check_spec(&spec);
    }
}

/// Every scalar type under both names, in every encoding, at its extremes: a fixed case the
/// property test need not draw.
#[test]
fn every_type_and_alias_at_its_extremes() {
    let extremes = |t: ScalarType| -> Vec<u64> {
        match t {
            ScalarType::F32 => [f32::MIN, f32::MAX, -0.0, 1e-45, f32::INFINITY, f32::NAN]
                .iter()
                .map(|v| u64::from(v.to_bits()))
                .collect(),
            ScalarType::F64 => [
                f64::MIN,
                f64::MAX,
                -0.0,
                5e-324,
                f64::NEG_INFINITY,
                f64::NAN,
            ]
            .iter()
            .map(|v| v.to_bits())
            .collect(),
            _ => {
                let mask = (1u64 << (8 * t.size())) - 1;
                vec![0, 1, mask, mask >> 1, (mask >> 1) + 1, 2]
            }
        }
    };
    for enc in ENCODINGS {
        for alias in [false, true] {
            let mut props = vec![
                Prop::Scalar(
                    "x".into(),
                    ScalarType::F64,
                    alias,
                    extremes(ScalarType::F64),
                ),
                Prop::Scalar(
                    "y".into(),
                    ScalarType::F32,
                    alias,
                    extremes(ScalarType::F32),
                ),
                Prop::Scalar("z".into(), ScalarType::F64, alias, vec![0; 6]),
            ];
            for t in ScalarType::ALL {
                props.push(Prop::Scalar(format!("p_{t}"), t, alias, extremes(t)));
            }
            props.push(Prop::List(
                "samples".into(),
                ScalarType::U32,
                ScalarType::F64,
                (0..6).map(|i| vec![f64::MAX.to_bits(); i]).collect(),
            ));
            for (c, t) in [
                (ScalarType::U8, ScalarType::I32),
                (ScalarType::I32, ScalarType::U16),
            ] {
                let spec = Spec {
                    enc,
                    n: 6,
                    props: props.clone(),
                    faces: Some((
                        c,
                        t,
                        vec![vec![0, 1, 2], vec![5, 4, 3, 2, 1], vec![3, 4]],
                        alias,
                    )),
                    sep: " ",
                    crlf: alias,
                    exp: alias,
                };
                check_spec(&spec);
            }
        }
    }
}

/// Configs and `.conf` files are read up to a documented limit: a larger file (a scan given
/// as the config by mistake) or an endless one (`/dev/zero`) is refused without reading it
/// all, with the file named.
#[test]
fn config_and_conf_files_are_read_up_to_a_limit() {
    let dir = tempfile::tempdir().unwrap();
    let conf = dir.path().join("big.conf");
    let mut text = "#".repeat(MAX_CONF_BYTES as usize - 1);
    text.push('\n');
    std::fs::write(&conf, &text).unwrap();
    assert_eq!(read_conf(&conf).unwrap(), Vec::new());
    text.push('\n');
    std::fs::write(&conf, &text).unwrap();
    let e = read_conf(&conf).unwrap_err();
    assert!(matches!(e, ConfError::Io { .. }), "{e:?}");
    let s = e.to_string();
    assert!(
        s.contains("big.conf") && s.contains("larger than 16777216 bytes"),
        "{s}"
    );

    let config = dir.path().join("big.yaml");
    std::fs::write(&config, &text).unwrap();
    let s = load_config(&config).unwrap_err().to_string();
    assert!(
        s.starts_with("cannot read config")
            && s.contains("big.yaml")
            && s.contains("larger than 16777216 bytes, the most a config may have"),
        "{s}"
    );
    std::fs::write(&config, b"version: 1\n\xff\n").unwrap();
    let s = load_config(&config).unwrap_err().to_string();
    assert!(
        s.contains("not UTF-8 text (invalid byte at offset 11)"),
        "{s}"
    );

    // A config naming the too-large .conf.
    std::fs::write(
        &config,
        "version: 1\njobs:\n  - name: a\n    stanford_conf: big.conf\n    output: { merged: o.ply }\n",
    )
    .unwrap();
    let e = load_config(&config).unwrap_err();
    let s = e.to_string();
    assert!(
        s.contains("big.yaml:4:20: jobs[0].stanford_conf: cannot read the Stanford .conf file")
            && s.contains("larger than 16777216 bytes"),
        "{s}"
    );

    let zero = Path::new("/dev/zero");
    if zero.exists() {
        let s = read_conf(zero).unwrap_err().to_string();
        assert!(s.contains("/dev/zero") && s.contains("larger than"), "{s}");
        let s = load_config(zero).unwrap_err().to_string();
        assert!(s.contains("/dev/zero") && s.contains("larger than"), "{s}");
    }
}

/// A config with a problem for each of many nodes is checked (in about linear time; no time
/// is asserted, speed belongs to benchmarks). The
/// problems were deduplicated, and unknown scan names listed, in quadratic time: the first
/// case took 11.8 s on the 2-core development machine before, about 1 s after (release).
#[test]
fn configs_with_many_problems_are_checked() {
    let mut text = String::from("version: 1\n");
    for i in 0..100_000 {
        text.push_str(&format!("k{i}: 1\n"));
    }
    text.push_str("jobs: []\n");
    let e = parse_config(&text, Path::new("/x/c.yaml")).unwrap_err();
    assert_eq!(e.problems().len(), 100_001);

    let mut text =
        String::from("version: 1\njobs:\n  - name: a\n    output: { merged: o.ply }\n    scans:\n");
    for i in 0..40_000 {
        text.push_str(&format!("      - {{ path: s{i}.ply }}\n"));
    }
    text.push_str("    denoise:\n");
    for i in 0..40_000 {
        text.push_str(&format!("      - t{i}\n"));
    }
    let e = parse_config(&text, Path::new("/x/c.yaml")).unwrap_err();
    assert_eq!(e.problems().len(), 40_000);
    assert!(e.problems()[0].message.contains("unknown scan name `t0`"));
}
