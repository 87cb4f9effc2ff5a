//! The visual report (`--html FILE`): one self-contained HTML file with, per job,
//! renders of the cloud before and after (PNG, base64 inline), the displacement, and
//! inline SVG plots (convergence, σ per scan, inter-scan residual, channels per
//! point, held points, phase times). No script, no style sheet or font from elsewhere,
//! no network; the same run gives the same bytes.

use std::fmt::Write as _;

use super::render::{self, Camera, Colouring, Image};
use super::{JobEntry, JobStatus, RunReport};
use crate::job::{JobPoints, JobReport};
use crate::pipeline::Status;

/// Render size, pixels.
pub const RENDER_WIDTH: usize = 800;
/// Render size, pixels.
pub const RENDER_HEIGHT: usize = 600;

/// The displacement colour map tops out at this quantile of |displacement| (so a few
/// large moves do not wash out the rest).
const DISPLACEMENT_QUANTILE: f64 = 0.99;

/// What the report shows of one job's points: the renders, already encoded, and the
/// per-point counts (the points themselves are not kept).
#[derive(Debug, Clone)]
pub struct JobVisual {
    /// The input cloud, shaded by normal (PNG).
    pub before_png: Vec<u8>,
    /// The denoised cloud, same camera (PNG).
    pub after_png: Vec<u8>,
    /// The denoised cloud coloured by |displacement| (PNG).
    pub displacement_png: Vec<u8>,
    /// |displacement| at the top of the colour map, world units.
    pub displacement_max: f64,
    /// Median and largest |displacement|, world units.
    pub displacement_median: f64,
    /// Largest |displacement|.
    pub displacement_largest: f64,
    /// Fraction of each render's pixels covered (before, after).
    pub coverage: [f64; 2],
    /// The view, in words.
    pub view: String,
    /// Per channel count (0, 1, …): points that moved and points held, last iteration.
    pub channels: Vec<[u64; 2]>,
    /// Per target scan: points held for no coverage, no normal, a non-finite update.
    pub held: Vec<[u64; 3]>,
    /// Seconds the renders took (set by the caller; not part of the job's time).
    pub render_s: f64,
}

/// Renders a job's points: the camera is fitted to the input cloud and used for every
/// image. `None` without a finite point or when PNG encoding fails.
pub fn job_visual(points: &JobPoints) -> Option<JobVisual> {
    let before: Vec<&[[f64; 3]]> = points.before.iter().map(|c| c.as_slice()).collect();
    let after: Vec<&[[f64; 3]]> = points.after.iter().map(|c| c.as_slice()).collect();
    let camera = Camera::fit(&before, RENDER_WIDTH, RENDER_HEIGHT)?;
    let shaded_before: Vec<(Vec<[f64; 3]>, f64)> =
        before.iter().map(|c| render::shading_normals(c)).collect();
    let shaded_after: Vec<(Vec<[f64; 3]>, f64)> =
        after.iter().map(|c| render::shading_normals(c)).collect();
    let mut spacings: Vec<f64> = shaded_before
        .iter()
        .map(|s| s.1)
        .filter(|s| *s > 0.0)
        .collect();
    spacings.sort_by(f64::total_cmp);
    let spacing = spacings.get(spacings.len() / 2).copied().unwrap_or(0.0);
    let radius = render::splat_radius(&camera, spacing);
    let before_pairs = pairs(&before, &shaded_before);
    let after_pairs = pairs(&after, &shaded_after);
    let before_image = render::render(&camera, &before_pairs, radius, Colouring::Shaded);
    let after_image = render::render(&camera, &after_pairs, radius, Colouring::Shaded);
    let displacement: Vec<f64> = before
        .iter()
        .zip(&after)
        .flat_map(|(b, a)| b.iter().zip(a.iter()))
        .map(|(p, q)| {
            let d = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
            (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
        })
        .map(|d| if d.is_finite() { d } else { 0.0 })
        .collect();
    let mut sorted = displacement.clone();
    sorted.sort_by(f64::total_cmp);
    let quantile = |q: f64| {
        sorted
            .get(((sorted.len().saturating_sub(1)) as f64 * q).round() as usize)
            .copied()
            .unwrap_or(0.0)
    };
    let largest = sorted.last().copied().unwrap_or(0.0);
    let top = quantile(DISPLACEMENT_QUANTILE);
    let top = if top > 0.0 { top } else { largest };
    let displacement_image = render::render(
        &camera,
        &after_pairs,
        radius,
        Colouring::Value {
            values: &displacement,
            max: top,
        },
    );
    let mut channels: Vec<[u64; 2]> = Vec::new();
    let mut held = Vec::new();
    for scan in &points.last {
        let mut h = [0u64; 3];
        for s in scan {
            let c = s.channels as usize;
            if channels.len() <= c {
                channels.resize(c + 1, [0; 2]);
            }
            let moved = s.status == Status::Moved;
            channels[c][usize::from(!moved)] += 1;
            match s.status {
                Status::Moved => {}
                Status::HeldNoCoverage => h[0] += 1,
                Status::Degenerate => h[1] += 1,
                Status::NonFinite => h[2] += 1,
            }
        }
        held.push(h);
    }
    Some(JobVisual {
        before_png: before_image.to_png().ok()?,
        after_png: after_image.to_png().ok()?,
        displacement_png: displacement_image.to_png().ok()?,
        displacement_max: top,
        displacement_median: quantile(0.5),
        displacement_largest: largest,
        coverage: [
            before_image.coverage(render::BACKGROUND),
            after_image.coverage(render::BACKGROUND),
        ],
        view: camera_words(&camera, &before_image),
        channels,
        held,
        render_s: 0.0,
    })
}

/// Each cloud with its normals.
fn pairs<'a>(
    clouds: &[&'a [[f64; 3]]],
    normals: &'a [(Vec<[f64; 3]>, f64)],
) -> Vec<render::Splats<'a>> {
    clouds
        .iter()
        .zip(normals)
        .map(|(c, n)| (*c, n.0.as_slice()))
        .collect()
}

/// The view in words, for the caption.
fn camera_words(camera: &Camera, image: &Image) -> String {
    format!(
        "orthographic, {} × {} px, {:.4e} world units per pixel; looking along the thinnest axis of the input's bounding box",
        image.width,
        image.height,
        1.0 / camera.scale()
    )
}

/// The whole report as HTML. `visuals[i]` belongs to `run.jobs[i]` (missing or `None`:
/// no renders for it).
pub fn html(run: &RunReport, visuals: &[Option<JobVisual>]) -> String {
    let mut s = String::with_capacity(1 << 20);
    s.push_str("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n");
    let title = match &run.config {
        Some(c) => format!("beltrami report: {}", c.display()),
        None => "beltrami report".to_string(),
    };
    let _ = writeln!(s, "<title>{}</title>", esc(&title));
    s.push_str(STYLE);
    s.push_str("</head>\n<body>\n");
    let _ = writeln!(s, "<h1>{}</h1>", esc(&title));
    let _ = writeln!(
        s,
        "<p class=\"meta\">beltrami {}, {} threads{}{}</p>",
        esc(&run.version),
        run.threads,
        if run.interrupted { ", interrupted" } else { "" },
        run.peak_rss_bytes
            .map(|b| format!(", peak memory {}", crate::resources::human(b)))
            .unwrap_or_default()
    );
    s.push_str("<nav><ul>\n");
    for (i, j) in run.jobs.iter().enumerate() {
        let _ = writeln!(
            s,
            "<li><a href=\"#job-{i}\">{}</a> <span class=\"status {}\">{}</span></li>",
            esc(&j.name),
            j.status.as_str(),
            j.status.as_str()
        );
    }
    s.push_str("</ul></nav>\n");
    for (i, j) in run.jobs.iter().enumerate() {
        job_section(&mut s, i, j, visuals.get(i).and_then(|v| v.as_ref()));
    }
    s.push_str("<h2>Summary</h2>\n<pre>");
    s.push_str(&esc(&run.summary()));
    s.push_str("</pre>\n</body>\n</html>\n");
    s
}

const STYLE: &str = "<style>
body{font-family:sans-serif;margin:1.5em;color:#222;max-width:1700px}
h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
.meta{color:#666}
.status{font-size:.8em;padding:.1em .5em;border-radius:.6em;background:#ddd}
.status.succeeded{background:#cfe8cf}.status.failed{background:#f3c4c4}
.status.skipped,.status.not_run{background:#e4e4e4}.status.interrupted{background:#f5dfb0}
pre{background:#f6f6f6;padding:.6em;overflow-x:auto;white-space:pre-wrap}
pre.error{background:#fbe3e3;color:#700}
table{border-collapse:collapse;margin:.5em 0}td,th{padding:.15em .8em;text-align:left;border-bottom:1px solid #eee}
.renders{display:flex;flex-wrap:wrap;gap:12px;align-items:flex-start}
figure{margin:0;border:1px solid #ddd;padding:6px;background:#fff;flex:1 1 460px;max-width:812px}
figure img{display:block;max-width:100%;height:auto}
figcaption{font-size:.85em;color:#444;max-width:800px}
.plots{display:grid;grid-template-columns:repeat(auto-fill,minmax(480px,1fr));gap:12px;margin-top:12px}
.plots svg{width:100%;height:auto;border:1px solid #ddd;background:#fff}
svg text{font-family:sans-serif}
</style>
";

fn job_section(s: &mut String, i: usize, j: &JobEntry, visual: Option<&JobVisual>) {
    let _ = writeln!(
        s,
        "<section id=\"job-{i}\">\n<h2>Job '{}' <span class=\"status {}\">{}</span></h2>",
        esc(&j.name),
        j.status.as_str(),
        j.status.as_str()
    );
    match (j.status, &j.report) {
        (JobStatus::Succeeded, Some(r)) => {
            let _ = writeln!(s, "<p>Finished in {:.1} s.</p>", j.seconds);
            facts_table(s, r);
            match visual {
                Some(v) => renders(s, v),
                None => s.push_str(
                    "<p>No renders (the points were not kept or have no finite coordinate).</p>\n",
                ),
            }
            plots(s, r, visual);
            if !r.notes.is_empty() {
                s.push_str("<h3>Notes</h3>\n<ul>\n");
                for n in &r.notes {
                    let _ = writeln!(s, "<li>{}</li>", esc(n));
                }
                s.push_str("</ul>\n");
            }
        }
        (JobStatus::Failed, _) => {
            let _ = writeln!(
                s,
                "<p>Failed after {:.1} s; nothing it would have written is left half-done.</p>\n<pre class=\"error\">{}</pre>",
                j.seconds,
                esc(j.error.as_deref().unwrap_or("unknown error"))
            );
        }
        (JobStatus::Skipped, _) => {
            s.push_str("<p>Skipped: finished in an earlier run (same fingerprint, every output present). Its details are in that run's report.</p>\n");
        }
        (JobStatus::Interrupted, _) => {
            s.push_str("<p>Interrupted before denoising; nothing written.</p>\n");
        }
        (JobStatus::NotRun, _) => s.push_str("<p>Not run.</p>\n"),
        (JobStatus::Running, _) | (JobStatus::Succeeded, None) => {
            s.push_str("<p>No result recorded.</p>\n")
        }
    }
    if !j.outputs.is_empty() {
        s.push_str("<p>Outputs:</p>\n<ul>\n");
        for o in &j.outputs {
            let _ = writeln!(
                s,
                "<li><code>{}</code> ({} bytes)</li>",
                esc(&o.path.display().to_string()),
                o.bytes
            );
        }
        s.push_str("</ul>\n");
    }
    s.push_str("</section>\n");
}

fn facts_table(s: &mut String, r: &JobReport) {
    let d = &r.denoise;
    let mut rows: Vec<(&str, String)> = vec![
        (
            "scans",
            format!("{} ({} denoised)", r.scans.len(), r.targets.len()),
        ),
        ("target points", r.target_points.to_string()),
        (
            "σ",
            format!(
                "{}{}",
                num(d.sigma),
                if d.sigma_estimated {
                    " (estimated)"
                } else {
                    " (given)"
                }
            ),
        ),
        ("radius R", num(d.scales.radius)),
        (
            "iterations",
            format!(
                "{}{}",
                d.iterations.len(),
                if d.stopped_early {
                    " (stopped by tol)"
                } else {
                    ""
                }
            ),
        ),
    ];
    let c = &r.inter_scan;
    if let (Some(x), Some(y)) = (c.before.overall, c.after.overall) {
        rows.push((
            "inter-scan residual",
            format!("{} → {} ({:.3})", num(x), num(y), y / x),
        ));
    }
    if let Some(last) = d.iterations.last() {
        rows.push((
            "mean channels per point",
            format!("{:.2}", last.mean_channels),
        ));
        rows.push((
            "held (last iteration)",
            format!(
                "{} no coverage, {} no normal, {} non-finite",
                last.held_no_coverage, last.degenerate_normal, last.non_finite
            ),
        ));
    }
    s.push_str("<table>\n");
    for (k, v) in rows {
        let _ = writeln!(s, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(&v));
    }
    s.push_str("</table>\n");
}

fn renders(s: &mut String, v: &JobVisual) {
    s.push_str("<div class=\"renders\">\n");
    let figure = |s: &mut String, id: &str, png: &[u8], alt: &str, caption: &str| {
        let _ = writeln!(
            s,
            "<figure><img id=\"{id}\" class=\"render\" width=\"{RENDER_WIDTH}\" height=\"{RENDER_HEIGHT}\" alt=\"{}\" src=\"data:image/png;base64,{}\"><figcaption>{}</figcaption></figure>",
            esc(alt),
            base64(png),
            esc(caption)
        );
    };
    figure(
        s,
        "before",
        &v.before_png,
        "the input cloud",
        &format!(
            "Before: the input points of the denoised scans, shaded by normal (PCA of each point's {} nearest points in its scan). {}.",
            12, v.view
        ),
    );
    figure(
        s,
        "after",
        &v.after_png,
        "the denoised cloud",
        "After: the denoised points, same camera and shading.",
    );
    figure(
        s,
        "displacement",
        &v.displacement_png,
        "the denoised cloud coloured by displacement",
        &format!(
            "Displacement: each denoised point coloured by how far it moved (median {}, largest {}; the colour bar tops out at the 99th percentile, {}), lightly shaded.",
            num(v.displacement_median),
            num(v.displacement_largest),
            num(v.displacement_max)
        ),
    );
    s.push_str(&colour_bar(v.displacement_max));
    s.push_str("</div>\n");
}

/// A vertical colour bar from 0 to `max` (world units).
fn colour_bar(max: f64) -> String {
    let stops = render::colour_map_stops();
    let mut s = String::from(
        "<svg class=\"colourbar\" width=\"110\" height=\"320\" viewBox=\"0 0 110 320\" role=\"img\" aria-label=\"colour bar\">\n<defs><linearGradient id=\"cmap\" x1=\"0\" y1=\"1\" x2=\"0\" y2=\"0\">",
    );
    for (k, c) in stops.iter().enumerate() {
        let _ = write!(
            s,
            "<stop offset=\"{:.3}\" stop-color=\"{c}\"/>",
            k as f64 / (stops.len() - 1) as f64
        );
    }
    s.push_str("</linearGradient></defs>\n<rect x=\"10\" y=\"20\" width=\"24\" height=\"280\" fill=\"url(#cmap)\" stroke=\"#444\"/>\n");
    for k in 0..=4 {
        let t = k as f64 / 4.0;
        let y = 300.0 - 280.0 * t;
        let _ = writeln!(
            s,
            "<line x1=\"34\" y1=\"{y:.1}\" x2=\"40\" y2=\"{y:.1}\" stroke=\"#444\"/><text x=\"43\" y=\"{:.1}\" font-size=\"11\">{}</text>",
            y + 4.0,
            esc(&num(t * max))
        );
    }
    s.push_str("<text x=\"4\" y=\"12\" font-size=\"11\">|displacement|</text>\n</svg>\n");
    s
}

fn plots(s: &mut String, r: &JobReport, visual: Option<&JobVisual>) {
    let d = &r.denoise;
    s.push_str("<div class=\"plots\">\n");
    if !d.iterations.is_empty() {
        let xs: Vec<f64> = d.iterations.iter().map(|i| i.iteration as f64).collect();
        s.push_str(&line_chart(
            "Convergence",
            "iteration",
            "|δ| (world units)",
            &xs,
            &[
                Series {
                    name: "mean |δ|".into(),
                    colour: "#1f77b4",
                    values: d
                        .iterations
                        .iter()
                        .map(|i| Some(i.mean_abs_delta))
                        .collect(),
                },
                Series {
                    name: "largest |δ|".into(),
                    colour: "#ff7f0e",
                    values: d.iterations.iter().map(|i| Some(i.max_abs_delta)).collect(),
                },
            ],
        ));
    }
    let names: Vec<String> = r.scans.iter().map(|c| c.name.clone()).collect();
    let sigma: Vec<Option<f64>> = r
        .scans
        .iter()
        .map(|c| c.sigma_estimate.or(c.sigma_given))
        .collect();
    let sigma_title = if sigma.iter().any(|v| v.is_some()) {
        "σ per scan (estimated or given; line: the job's σ)"
    } else {
        "σ per scan (the job's σ for every scan)"
    };
    let sigma: Vec<Option<f64>> = sigma.iter().map(|v| v.or(Some(d.sigma))).collect();
    s.push_str(&bar_chart(
        sigma_title,
        "scan",
        "σ (world units)",
        &names,
        &[Series {
            name: "σ".into(),
            colour: "#2ca02c",
            values: sigma,
        }],
        Some(d.sigma),
    ));
    let c = &r.inter_scan;
    s.push_str(&bar_chart(
        "Inter-scan residual per scan, before and after",
        "scan",
        "median distance to the others' planes",
        &names,
        &[
            Series {
                name: "before".into(),
                colour: "#d62728",
                values: c.before.per_scan.clone(),
            },
            Series {
                name: "after".into(),
                colour: "#1f77b4",
                values: c.after.per_scan.clone(),
            },
        ],
        None,
    ));
    if let Some(v) = visual {
        let bins: Vec<String> = (0..v.channels.len()).map(|c| c.to_string()).collect();
        s.push_str(&histogram(
            "Channels per point (last iteration)",
            "channels taking part",
            "points",
            &bins,
            &[
                Series {
                    name: "moved".into(),
                    colour: "#1f77b4",
                    values: v.channels.iter().map(|c| Some(c[0] as f64)).collect(),
                },
                Series {
                    name: "held".into(),
                    colour: "#d62728",
                    values: v.channels.iter().map(|c| Some(c[1] as f64)).collect(),
                },
            ],
        ));
        let targets: Vec<String> = r
            .targets
            .iter()
            .map(|&t| r.scans.get(t).map_or(t.to_string(), |c| c.name.clone()))
            .collect();
        let reason = |k: usize| v.held.iter().map(|h| Some(h[k] as f64)).collect();
        s.push_str(&histogram(
            "Held points per denoised scan (last iteration)",
            "scan",
            "points held",
            &targets,
            &[
                Series {
                    name: "no coverage".into(),
                    colour: "#9467bd",
                    values: reason(0),
                },
                Series {
                    name: "no normal".into(),
                    colour: "#8c564b",
                    values: reason(1),
                },
                Series {
                    name: "non-finite".into(),
                    colour: "#e377c2",
                    values: reason(2),
                },
            ],
        ));
    }
    let t = &d.timings;
    let phases: Vec<(String, f64)> = [
        ("reading", r.load_s),
        ("k-d trees", t.trees_s),
        ("σ estimate", t.sigma_s),
        ("registration", t.registration_s),
        ("scales", t.scales_s),
        ("neighbours", t.neighbors_s),
        ("scan meshes", t.meshes_s),
        ("iterations", t.iterations_s),
        ("twicing", t.twicing_s),
        ("inter-scan", r.inter_scan_s),
        ("writing", r.write_s),
    ]
    .into_iter()
    .map(|(n, v)| (n.to_string(), v))
    .chain(visual.map(|v| ("report renders".to_string(), v.render_s)))
    .collect();
    s.push_str(&hbar_chart("Phase times", "seconds", &phases));
    s.push_str("</div>\n");
}

/// One data series of a chart.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend entry.
    pub name: String,
    /// CSS colour.
    pub colour: &'static str,
    /// One value per category (or x); `None`: no bar or point.
    pub values: Vec<Option<f64>>,
}

const W: f64 = 480.0;
const H: f64 = 280.0;
const LEFT: f64 = 70.0;
const RIGHT: f64 = 12.0;
const TOP: f64 = 34.0;
const BOTTOM: f64 = 48.0;

fn svg_open(title: &str) -> String {
    format!(
        "<svg class=\"plot\" viewBox=\"0 0 {W} {H}\" role=\"img\" aria-label=\"{t}\">\n<text x=\"{x}\" y=\"18\" font-size=\"13\" text-anchor=\"middle\" font-weight=\"bold\">{t}</text>\n",
        t = esc(title),
        x = W / 2.0
    )
}

fn legend(s: &mut String, series: &[Series]) {
    if series.len() < 2 {
        return;
    }
    let mut x = LEFT + 8.0;
    for se in series {
        let _ = writeln!(
            s,
            "<rect x=\"{x:.1}\" y=\"{:.1}\" width=\"10\" height=\"10\" fill=\"{}\"/><text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\">{}</text>",
            TOP + 2.0,
            se.colour,
            x + 14.0,
            TOP + 11.0,
            esc(&se.name)
        );
        x += 24.0 + 6.5 * se.name.chars().count() as f64;
    }
}

/// Axis labels and horizontal grid lines for `[lo, hi]`, `ticks` at `y(v)`.
fn y_axis(s: &mut String, ticks: &[f64], y: impl Fn(f64) -> f64, x_label: &str, y_label: &str) {
    for &t in ticks {
        let py = y(t);
        let _ = writeln!(
            s,
            "<line x1=\"{LEFT}\" y1=\"{py:.1}\" x2=\"{:.1}\" y2=\"{py:.1}\" stroke=\"#e4e4e4\"/><text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\" text-anchor=\"end\">{}</text>",
            W - RIGHT,
            LEFT - 4.0,
            py + 3.5,
            esc(&num(t))
        );
    }
    let _ = writeln!(
        s,
        "<line x1=\"{LEFT}\" y1=\"{TOP}\" x2=\"{LEFT}\" y2=\"{b:.1}\" stroke=\"#444\"/><line x1=\"{LEFT}\" y1=\"{b:.1}\" x2=\"{r:.1}\" y2=\"{b:.1}\" stroke=\"#444\"/>",
        b = H - BOTTOM,
        r = W - RIGHT
    );
    let _ = writeln!(
        s,
        "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"middle\">{}</text>",
        LEFT + (W - LEFT - RIGHT) / 2.0,
        H - 6.0,
        esc(x_label)
    );
    let _ = writeln!(
        s,
        "<text x=\"14\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"middle\" transform=\"rotate(-90 14 {:.1})\">{}</text>",
        TOP + (H - TOP - BOTTOM) / 2.0,
        TOP + (H - TOP - BOTTOM) / 2.0,
        esc(y_label)
    );
}

/// Round tick values from 0 to at least `max` (about five).
fn ticks(max: f64) -> Vec<f64> {
    if !(max.is_finite() && max > 0.0) {
        return vec![0.0, 1.0];
    }
    let raw = max / 5.0;
    let p = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * p)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * p);
    let n = (max / step).ceil().max(1.0) as usize;
    (0..=n).map(|k| k as f64 * step).collect()
}

/// A grouped bar chart (one group per category); `reference` draws a dashed line.
pub fn bar_chart(
    title: &str,
    x_label: &str,
    y_label: &str,
    categories: &[String],
    series: &[Series],
    reference: Option<f64>,
) -> String {
    let mut s = svg_open(title);
    let max = series
        .iter()
        .flat_map(|se| se.values.iter().flatten())
        .chain(reference.iter())
        .copied()
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    let ticks = ticks(max);
    let top = *ticks.last().unwrap_or(&1.0);
    let plot_h = H - TOP - BOTTOM - 16.0;
    let y = |v: f64| H - BOTTOM - plot_h * (v / top).clamp(0.0, 1.0);
    y_axis(&mut s, &ticks, y, x_label, y_label);
    let n = categories.len().max(1);
    let group = (W - LEFT - RIGHT) / n as f64;
    let bar = (group * 0.8 / series.len().max(1) as f64).max(0.5);
    let label_every = (n as f64 / 24.0).ceil().max(1.0) as usize;
    for (k, cat) in categories.iter().enumerate() {
        let gx = LEFT + group * k as f64 + group * 0.1;
        for (m, se) in series.iter().enumerate() {
            let Some(v) = se.values.get(k).copied().flatten() else {
                continue;
            };
            let v = if v.is_finite() { v } else { 0.0 };
            let (y0, y1) = (y(v), H - BOTTOM);
            let _ = writeln!(
                s,
                "<rect class=\"bar\" x=\"{:.2}\" y=\"{y0:.2}\" width=\"{bar:.2}\" height=\"{:.2}\" fill=\"{}\"><title>{}: {}</title></rect>",
                gx + bar * m as f64,
                (y1 - y0).max(0.0),
                se.colour,
                esc(&format!("{cat} {}", se.name)),
                esc(&num(v))
            );
        }
        if k % label_every == 0 {
            let _ = writeln!(
                s,
                "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\" text-anchor=\"middle\">{}</text>",
                LEFT + group * (k as f64 + 0.5),
                H - BOTTOM + 13.0,
                esc(&shorten(cat, (group / 6.0).max(3.0) as usize * label_every))
            );
        }
    }
    if let Some(r) = reference.filter(|r| r.is_finite()) {
        let py = y(r);
        let _ = writeln!(
            s,
            "<line x1=\"{LEFT}\" y1=\"{py:.1}\" x2=\"{:.1}\" y2=\"{py:.1}\" stroke=\"#333\" stroke-dasharray=\"5,3\"/>",
            W - RIGHT
        );
    }
    legend(&mut s, series);
    s.push_str("</svg>\n");
    s
}

/// A histogram: one bar per bin and series (bins as categories).
pub fn histogram(
    title: &str,
    x_label: &str,
    y_label: &str,
    bins: &[String],
    series: &[Series],
) -> String {
    bar_chart(title, x_label, y_label, bins, series, None)
}

/// A line chart over `xs`, log-scaled in y when every value is positive.
pub fn line_chart(
    title: &str,
    x_label: &str,
    y_label: &str,
    xs: &[f64],
    series: &[Series],
) -> String {
    let values: Vec<f64> = series
        .iter()
        .flat_map(|se| se.values.iter().flatten())
        .copied()
        .filter(|v| v.is_finite())
        .collect();
    let log = !values.is_empty() && values.iter().all(|v| *v > 0.0);
    let mut s = svg_open(&if log {
        format!("{title} (log scale)")
    } else {
        title.to_string()
    });
    let plot_h = H - TOP - BOTTOM - 16.0;
    let (ticks, y): (Vec<f64>, Box<dyn Fn(f64) -> f64>) = if log {
        let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = values.iter().copied().fold(0.0, f64::max);
        let (a, b) = (
            lo.log10().floor(),
            hi.log10().ceil().max(lo.log10().floor() + 1.0),
        );
        let ticks = (a as i32..=b as i32).map(|e| 10f64.powi(e)).collect();
        (
            ticks,
            Box::new(move |v: f64| {
                H - BOTTOM - plot_h * ((v.max(1e-300).log10() - a) / (b - a)).clamp(0.0, 1.0)
            }),
        )
    } else {
        let t = ticks(values.iter().copied().fold(0.0, f64::max));
        let top = *t.last().unwrap_or(&1.0);
        (
            t,
            Box::new(move |v: f64| H - BOTTOM - plot_h * (v / top).clamp(0.0, 1.0)),
        )
    };
    y_axis(&mut s, &ticks, &y, x_label, y_label);
    let (x0, x1) = (
        xs.iter().copied().fold(f64::INFINITY, f64::min),
        xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    let span = if x1 > x0 { x1 - x0 } else { 1.0 };
    let x = |v: f64| LEFT + 10.0 + (W - LEFT - RIGHT - 20.0) * (v - x0) / span;
    let x_ticks = ticks_between(x0, x1);
    for t in x_ticks {
        let _ = writeln!(
            s,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\" text-anchor=\"middle\">{}</text>",
            x(t),
            H - BOTTOM + 13.0,
            esc(&num(t))
        );
    }
    for se in series {
        let pts: Vec<String> = xs
            .iter()
            .zip(&se.values)
            .filter_map(|(&xv, v)| v.filter(|v| v.is_finite()).map(|v| (xv, v)))
            .map(|(xv, v)| format!("{:.1},{:.1}", x(xv), y(v)))
            .collect();
        let _ = writeln!(
            s,
            "<polyline class=\"line\" fill=\"none\" stroke=\"{}\" stroke-width=\"2\" points=\"{}\"/>",
            se.colour,
            pts.join(" ")
        );
        if pts.len() <= 60 {
            for p in &pts {
                let (px, py) = p.split_once(',').unwrap_or(("0", "0"));
                let _ = writeln!(
                    s,
                    "<circle cx=\"{px}\" cy=\"{py}\" r=\"2.5\" fill=\"{}\"/>",
                    se.colour
                );
            }
        }
    }
    legend(&mut s, series);
    s.push_str("</svg>\n");
    s
}

/// Whole-number x ticks from `lo` to `hi` (at most about ten).
fn ticks_between(lo: f64, hi: f64) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) {
        return Vec::new();
    }
    let step = (((hi - lo) / 10.0).ceil()).max(1.0);
    let mut t = Vec::new();
    let mut v = lo;
    while v <= hi + 1e-9 && t.len() < 64 {
        t.push(v);
        v += step;
    }
    t
}

/// A horizontal bar chart of named values (one bar each).
pub fn hbar_chart(title: &str, x_label: &str, rows: &[(String, f64)]) -> String {
    let mut s = svg_open(title);
    let left = 100.0;
    let max = rows
        .iter()
        .map(|r| r.1)
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    let ticks = ticks(max);
    let top = *ticks.last().unwrap_or(&1.0);
    let plot_w = W - left - RIGHT - 10.0;
    let x = |v: f64| left + plot_w * (v / top).clamp(0.0, 1.0);
    let row_h = (H - TOP - BOTTOM) / rows.len().max(1) as f64;
    for &t in &ticks {
        let px = x(t);
        let _ = writeln!(
            s,
            "<line x1=\"{px:.1}\" y1=\"{TOP}\" x2=\"{px:.1}\" y2=\"{:.1}\" stroke=\"#e4e4e4\"/><text x=\"{px:.1}\" y=\"{:.1}\" font-size=\"10\" text-anchor=\"middle\">{}</text>",
            H - BOTTOM,
            H - BOTTOM + 13.0,
            esc(&num(t))
        );
    }
    for (k, (name, v)) in rows.iter().enumerate() {
        let v = if v.is_finite() { *v } else { 0.0 };
        let y0 = TOP + row_h * k as f64 + row_h * 0.15;
        let _ = writeln!(
            s,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\" text-anchor=\"end\">{}</text><rect class=\"bar\" x=\"{left}\" y=\"{y0:.2}\" width=\"{:.2}\" height=\"{:.2}\" fill=\"#17becf\"><title>{}: {} s</title></rect><text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\">{:.2}</text>",
            left - 4.0,
            y0 + row_h * 0.35 + 3.5,
            esc(name),
            (x(v) - left).max(0.0),
            row_h * 0.7,
            esc(name),
            esc(&num(v)),
            x(v) + 3.0,
            y0 + row_h * 0.35 + 3.5,
            v
        );
    }
    let _ = writeln!(
        s,
        "<line x1=\"{left}\" y1=\"{TOP}\" x2=\"{left}\" y2=\"{b:.1}\" stroke=\"#444\"/><text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"middle\">{}</text>",
        left + plot_w / 2.0,
        H - 6.0,
        esc(x_label),
        b = H - BOTTOM
    );
    s.push_str("</svg>\n");
    s
}

/// `text` cut to at most `n` characters (with an ellipsis).
fn shorten(text: &str, n: usize) -> String {
    if text.chars().count() <= n {
        text.to_string()
    } else {
        let mut t: String = text.chars().take(n.saturating_sub(1)).collect();
        t.push('…');
        t
    }
}

/// A number for people: four significant digits (whole numbers below 10⁷ in full),
/// exponent form when very small or large.
fn num(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if !v.is_finite() {
        "—".into()
    } else if (1e-2..1e7).contains(&v.abs()) {
        let digits = (3 - v.abs().log10().floor() as i32).clamp(0, 6) as usize;
        let t = format!("{v:.digits$}");
        if t.contains('.') {
            t.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            t
        }
    } else {
        // 1.250e-4 → 1.25e-4, 1.000e-3 → 1e-3.
        let t = format!("{v:.3e}");
        match t.split_once('e') {
            Some((m, e)) if m.contains('.') => {
                format!("{}e{e}", m.trim_end_matches('0').trim_end_matches('.'))
            }
            _ => t,
        }
    }
}

/// Escapes text for HTML content and attribute values.
pub fn esc(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// Standard base64 with padding (RFC 4648).
pub fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(ALPHABET[((n >> (18 - 6 * k)) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::PointState;

    #[test]
    fn base64_matches_the_rfc_vectors() {
        for (input, want) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(input.as_bytes()), want);
        }
    }

    #[test]
    fn a_histogram_has_one_bar_per_bin_and_series() {
        let bins: Vec<String> = (0..7).map(|k| k.to_string()).collect();
        let one = Series {
            name: "a".into(),
            colour: "#000",
            values: (0..7).map(|k| Some(k as f64 * 10.0)).collect(),
        };
        let svg = histogram("t", "x", "y", &bins, std::slice::from_ref(&one));
        assert_eq!(svg.matches("class=\"bar\"").count(), 7);
        let mut two = one.clone();
        two.values[3] = None;
        let svg = histogram("t", "x", "y", &bins, &[one, two]);
        assert_eq!(svg.matches("class=\"bar\"").count(), 13);
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    }

    #[test]
    fn numbers_and_ticks_read_well() {
        assert_eq!(num(0.0), "0");
        assert_eq!(num(1.23456), "1.235");
        assert_eq!(num(1500.0), "1500");
        assert_eq!(num(150000.0), "150000");
        assert_eq!(num(2.5e-4), "2.5e-4");
        assert_eq!(num(1e-3), "1e-3");
        assert_eq!(num(-2.5e7), "-2.5e7");
        assert_eq!(
            ticks(0.87),
            vec![0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]
        );
        assert_eq!(ticks(0.0), vec![0.0, 1.0]);
        assert_eq!(
            esc("<a href=\"x\">&'"),
            "&lt;a href=&quot;x&quot;&gt;&amp;&#39;"
        );
    }

    /// A synthetic job: a noisy plane denoised to a flat one.
    fn points() -> JobPoints {
        let mut before = Vec::new();
        let mut after = Vec::new();
        for i in 0..60 {
            for j in 0..40 {
                let (x, y) = (i as f64 * 0.01, j as f64 * 0.01);
                let z = 0.002 * (((i * 7 + j * 13) % 11) as f64 / 11.0 - 0.5);
                before.push([x, y, z]);
                after.push([x, y, 0.0]);
            }
        }
        let n = before.len();
        let last = (0..n)
            .map(|k| PointState {
                channels: (k % 3) as u16,
                status: if k % 3 == 0 {
                    Status::HeldNoCoverage
                } else {
                    Status::Moved
                },
            })
            .collect();
        JobPoints {
            before: vec![before],
            after: vec![after],
            last: vec![last],
        }
    }

    #[test]
    fn renders_are_non_blank_and_the_page_is_self_contained() {
        let v = job_visual(&points()).unwrap();
        assert!(
            v.coverage[0] > 0.3 && v.coverage[1] > 0.3,
            "{:?}",
            v.coverage
        );
        assert_eq!(v.channels, vec![[0, 800], [800, 0], [800, 0]]);
        assert_eq!(v.held, vec![[800, 0, 0]]);
        assert!(v.displacement_largest > 0.0 && v.displacement_largest <= 0.001 + 1e-12);
        let mut failed = JobEntry::new("broken <job>", JobStatus::Failed);
        failed.error = Some("scan 'a': no such file".into());
        let run = RunReport {
            version: "0.1.0".into(),
            config: None,
            threads: 2,
            interrupted: false,
            finished: true,
            jobs: vec![failed, JobEntry::new("later", JobStatus::NotRun)],
            peak_rss_bytes: None,
        };
        let mut figures = String::new();
        renders(&mut figures, &v);
        assert_eq!(figures.matches("src=\"data:image/png;base64,").count(), 3);
        let page = html(&run, &[None, Some(v.clone())]);
        assert!(page.starts_with("<!DOCTYPE html>"));
        assert!(page.contains("broken &lt;job&gt;"));
        assert!(page.contains("<pre class=\"error\">scan &#39;a&#39;: no such file</pre>"));
        for text in [&page, &figures] {
            for bad in ["http://", "https://", "<script", "url(http", "@import"] {
                assert!(!text.contains(bad), "{bad}");
            }
        }
        assert_eq!(page, html(&run, &[None, Some(v)]), "deterministic");
    }
}
