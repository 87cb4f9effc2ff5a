//! `--html`: the visual report on a small synthetic set: self-contained, both renders
//! non-blank, deterministic renders, outputs unchanged, bad paths refused, a failed
//! job shown with its error.

use beltrami::synthetic::Shape;

use crate::support::*;

const SPHERE: Shape = Shape::Sphere {
    centre: [0.0, 0.0, 0.0],
    radius: 1.0,
};

/// Decodes standard base64 (the test's own decoder, independent of the writer's).
fn unbase64(text: &str) -> Vec<u8> {
    let value = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    };
    let mut out = Vec::new();
    for chunk in text.as_bytes().chunks(4) {
        let n = chunk.iter().take_while(|&&c| c != b'=').count();
        let mut v = 0u32;
        for (k, &c) in chunk.iter().enumerate() {
            v |= u32::from(if k < n { value(c) } else { 0 }) << (18 - 6 * k);
        }
        out.extend_from_slice(&v.to_be_bytes()[1..n]);
    }
    out
}

/// The inline PNG images of a page, in order, by their `id`.
fn images(page: &str) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for part in page.split("<img ").skip(1) {
        let id = part
            .split("id=\"")
            .nth(1)
            .and_then(|r| r.split('"').next())
            .unwrap_or("")
            .to_string();
        let data = part
            .split("src=\"data:image/png;base64,")
            .nth(1)
            .and_then(|r| r.split('"').next())
            .expect("an inline PNG");
        out.push((id, unbase64(data)));
    }
    out
}

/// Width, height, and the share of pixels that are not the white background, and
/// how many distinct colours there are.
fn png_stats(png: &[u8]) -> (u32, u32, f64, usize) {
    let decoder = png::Decoder::new(std::io::Cursor::new(png));
    let mut reader = decoder.read_info().expect("a PNG");
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).expect("PNG data");
    assert_eq!(info.color_type, png::ColorType::Rgb);
    let pixels = &buf[..info.buffer_size()];
    let set = pixels
        .chunks_exact(3)
        .filter(|c| *c != [255, 255, 255])
        .count();
    let mut colours: Vec<&[u8]> = pixels.chunks_exact(3).collect();
    colours.sort();
    colours.dedup();
    (
        info.width,
        info.height,
        set as f64 / (info.width * info.height) as f64,
        colours.len(),
    )
}

#[test]
fn html_report_shows_both_renders_and_changes_no_output() {
    let set = synth_set(SPHERE, 0.01, 3, 40, 21, "  flow: { iterations: 3 }\n");
    let cfg = set.config.to_str().unwrap();
    let dir = set.dir.path();
    let merged = dir.join("out/denoised.ply");
    let plain = beltrami(&["run", cfg, "--quiet", "--threads", "2"]);
    assert!(plain.status.success(), "{}", stderr(&plain));
    let without = bytes(&merged);
    let html = dir.join("reports/run.html");
    let json = dir.join("reports/run.json");
    let out = beltrami(&[
        "run",
        cfg,
        "--quiet",
        "--threads",
        "2",
        "--html",
        html.to_str().unwrap(),
        "--report",
        json.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(bytes(&merged), without, "--html changed the output");
    let raw = bytes(&html);
    assert!(raw.len() < 5 << 20, "{} bytes", raw.len());
    let page = String::from_utf8(raw).unwrap();
    assert!(page.starts_with("<!DOCTYPE html>") && page.ends_with("</html>\n"));
    for bad in ["http://", "https://", "<script", "<link", "@import"] {
        assert!(!page.contains(bad), "the page has {bad}");
    }
    // Convergence, σ, inter-scan, channels, held, phase times, and the colour bar.
    assert!(
        page.matches("<svg").count() >= 7,
        "{}",
        page.matches("<svg").count()
    );
    assert_eq!(page.matches("<svg").count(), page.matches("</svg>").count());
    assert!(page.contains("Convergence") && page.contains("Channels per point"));
    let imgs = images(&page);
    let ids: Vec<&str> = imgs.iter().map(|i| i.0.as_str()).collect();
    assert_eq!(ids, ["before", "after", "displacement"]);
    for (id, png) in &imgs {
        let (w, h, covered, colours) = png_stats(png);
        eprintln!(
            "{id}: {w} × {h}, {:.1} % covered, {colours} colours",
            100.0 * covered
        );
        assert_eq!((w, h), (800, 600));
        assert!(covered > 0.05 && covered < 0.95, "{id}: {covered}");
        assert!(colours > 20, "{id}: {colours} colours");
    }
    assert_ne!(imgs[0].1, imgs[1].1, "before and after render the same");
    // The renders are deterministic: another thread count gives the same images.
    let again = dir.join("again.html");
    let out = beltrami(&[
        "run",
        cfg,
        "--quiet",
        "--threads",
        "1",
        "--html",
        again.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let page2 = String::from_utf8(bytes(&again)).unwrap();
    assert_eq!(images(&page2), imgs);
    // The JSON report is unchanged by --html (no per-point data in it).
    let report: serde_json::Value = serde_json::from_slice(&bytes(&json)).unwrap();
    assert!(report["jobs"][0]["report"].get("points").is_none());
}

#[test]
fn html_paths_that_are_inputs_or_the_report_are_refused() {
    let set = synth_set(SPHERE, 0.01, 3, 20, 22, "");
    let cfg = set.config.to_str().unwrap();
    let scan = set.scans[0].to_str().unwrap();
    let before = bytes(&set.scans[0]);
    let out = beltrami(&["run", cfg, "--html", scan]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--html"), "{}", stderr(&out));
    assert_eq!(bytes(&set.scans[0]), before);
    let same = set.dir.path().join("r.out");
    let same = same.to_str().unwrap();
    let out = beltrami(&["run", cfg, "--html", same, "--report", same]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--report file"), "{}", stderr(&out));
    assert!(!set.dir.path().join("out").exists(), "nothing ran");
}

#[test]
fn a_failed_job_is_shown_with_its_error_and_denoise_writes_html() {
    let set = synth_set(SPHERE, 0.01, 3, 20, 23, "");
    std::fs::write(&set.scans[1], b"ply\nformat nonsense\n").unwrap();
    let html = set.dir.path().join("failed.html");
    let out = beltrami(&[
        "run",
        set.config.to_str().unwrap(),
        "--quiet",
        "--html",
        html.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let page = String::from_utf8(bytes(&html)).unwrap();
    assert!(page.contains("<span class=\"status failed\">failed</span>"));
    assert!(page.contains("<pre class=\"error\">"), "{page}");
    assert!(page.contains("view1.ply"), "the error names the file");
    assert!(images(&page).is_empty());

    // `denoise` takes --html too; view2 is in the world frame.
    let plain = set.dir.path().join("plain.ply");
    let html = set.dir.path().join("denoise.html");
    let out = beltrami(&[
        "denoise",
        set.scans[2].to_str().unwrap(),
        "-o",
        plain.to_str().unwrap(),
        "--sigma",
        "0.01",
        "--iterations",
        "2",
        "--quiet",
        "--html",
        html.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let page = String::from_utf8(bytes(&html)).unwrap();
    let imgs = images(&page);
    assert_eq!(imgs.len(), 3);
    assert!(png_stats(&imgs[1].1).2 > 0.05);
}
