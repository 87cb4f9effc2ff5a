//! A small software renderer for the visual report: orthographic point splatting
//! with a z-buffer, Lambert shading by per-point normal, or colouring by a value
//! (|displacement|) through a colour map. Pure and deterministic: the same points
//! give the same pixels.

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::neighborhood::ScanIndex;
use crate::normals::CovarianceAccumulator;

/// Background colour (white).
pub const BACKGROUND: [u8; 3] = [255, 255, 255];

/// Base colour of a shaded surface (light blue-grey).
const SURFACE: [f64; 3] = [205.0, 212.0, 224.0];

/// Neighbours of a point for its shading normal (PCA, within its own scan).
const NORMAL_K: usize = 12;

/// Largest splat radius, pixels.
const MAX_SPLAT: usize = 6;

/// An RGB image, 8 bits per channel, rows top to bottom.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `width × height × 3` bytes.
    pub rgb: Vec<u8>,
}

impl Image {
    /// An image filled with `colour`.
    pub fn new(width: usize, height: usize, colour: [u8; 3]) -> Image {
        Image {
            width,
            height,
            rgb: colour.repeat(width * height),
        }
    }

    /// The colour at `(x, y)`.
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = 3 * (y * self.width + x);
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// Fraction of pixels that differ from `background`.
    pub fn coverage(&self, background: [u8; 3]) -> f64 {
        let n = self.width * self.height;
        let set = self
            .rgb
            .chunks_exact(3)
            .filter(|c| *c != background.as_slice())
            .count();
        set as f64 / n.max(1) as f64
    }

    /// The image as a PNG file (deterministic bytes).
    pub fn to_png(&self) -> Result<Vec<u8>, png::EncodingError> {
        let mut out = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut out, self.width as u32, self.height as u32);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            enc.set_compression(png::Compression::High);
            let mut w = enc.write_header()?;
            w.write_image_data(&self.rgb)?;
            w.finish()?;
        }
        Ok(out)
    }
}

/// An orthographic camera fitted to a cloud: it looks along the axis in which the
/// cloud's bounding box is thinnest (from its positive side), with the box's
/// longer remaining axis to the right, so the largest face of the box fills the image.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// World point at the image centre.
    centre: Vector3<f64>,
    /// Unit vectors: image right, image up, and towards the viewer.
    right: Vector3<f64>,
    up: Vector3<f64>,
    toward: Vector3<f64>,
    /// Pixels per world unit.
    scale: f64,
}

impl Camera {
    /// Fits a camera to the finite points of `clouds` for a `width × height` image
    /// (5 % margin; the farthest 0.1 % of points on each side of each axis may fall
    /// outside); `None` without a finite point or for an empty image.
    pub fn fit(clouds: &[&[[f64; 3]]], width: usize, height: usize) -> Option<Camera> {
        if width == 0 || height == 0 {
            return None;
        }
        let (lo, hi) = robust_box(clouds)?;
        let extent = [0, 1, 2].map(|a| hi[a] - lo[a]);
        // Thinnest axis: the view; of the other two, the longer one is the right.
        let mut axes = [0usize, 1, 2];
        axes.sort_by(|&a, &b| extent[a].total_cmp(&extent[b]).then(a.cmp(&b)));
        let unit = |a: usize| {
            let mut v = Vector3::zeros();
            v[a] = 1.0;
            v
        };
        let toward = unit(axes[0]);
        // A wide image has the longest axis to the right, a tall one has it up.
        let up = unit(if width >= height { axes[1] } else { axes[2] });
        let right = up.cross(&toward);
        let centre = Vector3::from([0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a])));
        let (w, h) = (extent_along(&lo, &hi, &right), extent_along(&lo, &hi, &up));
        let margin = 0.9;
        let scale = (margin * width as f64 / w.max(f64::MIN_POSITIVE))
            .min(margin * height as f64 / h.max(f64::MIN_POSITIVE));
        let scale = if scale.is_finite() && scale > 0.0 {
            scale
        } else {
            1.0
        };
        Some(Camera {
            width,
            height,
            centre,
            right,
            up,
            toward,
            scale,
        })
    }

    /// Pixel coordinates (x right, y down) and depth (larger is nearer) of `p`.
    pub fn project(&self, p: &[f64; 3]) -> (f64, f64, f64) {
        let d = Vector3::from(*p) - self.centre;
        let x = 0.5 * self.width as f64 + self.scale * d.dot(&self.right);
        let y = 0.5 * self.height as f64 - self.scale * d.dot(&self.up);
        (x, y, d.dot(&self.toward))
    }

    /// Pixels per world unit.
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// The light: from the viewer, a little above and to the left.
    fn light(&self) -> Vector3<f64> {
        (self.toward + 0.45 * self.up - 0.3 * self.right).normalize()
    }
}

/// The bounding box of the finite points without the farthest [`OUTLIER_SHARE`] on each
/// side of each axis (a stray point does not shrink the object), padded by
/// [`BOX_PADDING`] of its extent.
fn robust_box(clouds: &[&[[f64; 3]]]) -> Option<([f64; 3], [f64; 3])> {
    let mut lo = [0.0; 3];
    let mut hi = [0.0; 3];
    for a in 0..3 {
        let mut v: Vec<f64> = clouds
            .iter()
            .flat_map(|c| c.iter())
            .filter(|p| p.iter().all(|x| x.is_finite()))
            .map(|p| p[a])
            .collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let cut = (v.len() as f64 * OUTLIER_SHARE).floor() as usize;
        let (l, h) = (v[cut], v[v.len() - 1 - cut]);
        let pad = BOX_PADDING * (h - l);
        lo[a] = l - pad;
        hi[a] = h + pad;
    }
    Some((lo, hi))
}

/// Share of points left out of the camera's box on each side of each axis.
const OUTLIER_SHARE: f64 = 0.001;

/// The camera's box is padded by this share of its extent on each side.
const BOX_PADDING: f64 = 0.01;

/// The length of the box `[lo, hi]` projected on the unit axis `axis`.
fn extent_along(lo: &[f64; 3], hi: &[f64; 3], axis: &Vector3<f64>) -> f64 {
    (0..3).map(|a| (hi[a] - lo[a]) * axis[a].abs()).sum()
}

/// Per-point shading normals and the median nearest-neighbour distance of one scan:
/// PCA over its `NORMAL_K` nearest points in the same scan. A point without a defined
/// normal gets a zero vector (shaded as facing the light at half strength).
pub fn shading_normals(points: &[[f64; 3]]) -> (Vec<[f64; 3]>, f64) {
    let Ok(index) = ScanIndex::build(points) else {
        return (vec![[0.0; 3]; points.len()], 0.0);
    };
    let per_point: Vec<([f64; 3], f64)> = points
        .par_iter()
        .map_init(Vec::new, |found, p| {
            found.clear();
            index.nearest(p, NORMAL_K, found);
            let origin = Vector3::from(*p);
            let mut acc = CovarianceAccumulator::new(origin);
            for &(j, _) in found.iter() {
                acc.add(&Vector3::from(points[j as usize]));
            }
            let nn = found
                .iter()
                .map(|&(_, d2)| d2)
                .find(|&d2| d2 > 0.0)
                .map_or(0.0, f64::sqrt);
            let n = acc
                .pca_normal(&Vector3::z())
                .map_or([0.0; 3], |e| [e.normal.x, e.normal.y, e.normal.z]);
            (n, nn)
        })
        .collect();
    let mut nn: Vec<f64> = per_point.iter().map(|p| p.1).filter(|d| *d > 0.0).collect();
    let spacing = if nn.is_empty() {
        0.0
    } else {
        let mid = nn.len() / 2;
        *nn.select_nth_unstable_by(mid, f64::total_cmp).1
    };
    (per_point.into_iter().map(|p| p.0).collect(), spacing)
}

/// The splat radius in pixels for points `spacing` world units apart: about half the
/// spacing on screen, so neighbouring splats touch, at most [`MAX_SPLAT`].
pub fn splat_radius(camera: &Camera, spacing: f64) -> usize {
    let px = 0.6 * spacing * camera.scale();
    if px.is_finite() && px > 0.0 {
        (px.ceil() as usize).min(MAX_SPLAT)
    } else {
        1
    }
}

/// Points and their normals (one per point), as [`render`] draws them.
pub type Splats<'a> = (&'a [[f64; 3]], &'a [[f64; 3]]);

/// How each point is coloured.
#[derive(Debug, Clone, Copy)]
pub enum Colouring<'a> {
    /// Lambert-shaded surface colour.
    Shaded,
    /// Its value in `values` through the colour map over `[0, max]`, lightly shaded.
    Value {
        /// One value per point (all clouds in order).
        values: &'a [f64],
        /// The value at the top of the colour map.
        max: f64,
    },
}

/// Renders clouds (each with one normal per point) as splats of `radius` pixels.
/// Later points win ties in depth; the result does not depend on the thread count.
pub fn render(
    camera: &Camera,
    clouds: &[Splats<'_>],
    radius: usize,
    colouring: Colouring<'_>,
) -> Image {
    let (w, h) = (camera.width, camera.height);
    let mut image = Image::new(w, h, BACKGROUND);
    let mut depth = vec![f64::NEG_INFINITY; w * h];
    let light = camera.light();
    let r = radius as isize;
    let r2 = (radius * radius + radius) as isize;
    let mut k = 0usize;
    for (points, normals) in clouds {
        for (p, n) in points.iter().zip(normals.iter()) {
            let index = k;
            k += 1;
            let (x, y, z) = camera.project(p);
            if !(x.is_finite() && y.is_finite() && z.is_finite()) {
                continue;
            }
            let n = Vector3::from(*n);
            let lambert = if n.norm_squared() > 0.0 {
                n.dot(&light).abs()
            } else {
                0.5
            };
            let colour = match colouring {
                Colouring::Shaded => {
                    let s = 0.18 + 0.82 * lambert;
                    SURFACE.map(|c| (c * s).round().clamp(0.0, 255.0) as u8)
                }
                Colouring::Value { values, max } => {
                    let v = values.get(index).copied().unwrap_or(0.0);
                    let t = if max > 0.0 { v / max } else { 0.0 };
                    let base = colour_map(t);
                    let s = 0.55 + 0.45 * lambert;
                    base.map(|c| (c as f64 * s).round().clamp(0.0, 255.0) as u8)
                }
            };
            let (cx, cy) = (x.floor() as isize, y.floor() as isize);
            for dy in -r..=r {
                let py = cy + dy;
                if py < 0 || py >= h as isize {
                    continue;
                }
                for dx in -r..=r {
                    let px = cx + dx;
                    if px < 0 || px >= w as isize || dx * dx + dy * dy > r2 {
                        continue;
                    }
                    let i = py as usize * w + px as usize;
                    if z >= depth[i] {
                        depth[i] = z;
                        image.rgb[3 * i..3 * i + 3].copy_from_slice(&colour);
                    }
                }
            }
        }
    }
    image
}

/// Control points of the colour map (viridis, 0 to 1).
const MAP: [[u8; 3]; 6] = [
    [68, 1, 84],
    [65, 68, 135],
    [42, 120, 142],
    [34, 168, 132],
    [122, 209, 81],
    [253, 231, 37],
];

/// The colour of `t` in `[0, 1]` (clamped; NaN gives the bottom colour).
pub fn colour_map(t: f64) -> [u8; 3] {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let f = t * (MAP.len() - 1) as f64;
    let i = (f.floor() as usize).min(MAP.len() - 2);
    let u = f - i as f64;
    let (a, b) = (MAP[i], MAP[i + 1]);
    [0, 1, 2].map(|c| (a[c] as f64 + u * (b[c] as f64 - a[c] as f64)).round() as u8)
}

/// The colour map's stops as CSS hex colours, bottom to top (for the SVG colour bar).
pub fn colour_map_stops() -> Vec<String> {
    MAP.iter()
        .map(|c| format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2]))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit square in the plane z = 0 sampled on an `n × n` grid.
    fn plane(n: usize) -> Vec<[f64; 3]> {
        let mut p = Vec::new();
        for i in 0..n {
            for j in 0..n {
                p.push([
                    i as f64 / (n - 1) as f64,
                    j as f64 / (n - 1) as f64 * 0.5,
                    0.0,
                ]);
            }
        }
        p
    }

    #[test]
    fn a_plane_renders_with_the_expected_coverage() {
        let points = plane(120);
        let camera = Camera::fit(&[&points], 200, 150).unwrap();
        let (normals, spacing) = shading_normals(&points);
        // Rows 1/119 apart, columns 0.5/119: the nearest neighbour is a column away.
        assert!((spacing - 0.5 / 119.0).abs() < 1e-9, "{spacing}");
        // The plane is viewed face on: the normal is ±z, the camera looks along z.
        assert!(normals.iter().all(|n| n[2].abs() > 0.999));
        let radius = splat_radius(&camera, spacing);
        let image = render(&camera, &[(&points, &normals)], radius, Colouring::Shaded);
        // 1 × 0.5 (less 0.1 % at each side, padded by 1 %) fitted with a 10 % margin
        // into 200 × 150: about 177 × 89 pixels.
        let expected = 177.0 * 89.0 / (200.0 * 150.0);
        let c = image.coverage(BACKGROUND);
        assert!(
            (c - expected).abs() < 0.03,
            "coverage {c}, expected {expected}"
        );
        // Uniformly lit: every covered pixel has the same colour, not the background.
        let centre = image.pixel(100, 75);
        assert_ne!(centre, BACKGROUND);
        assert_eq!(image.pixel(5, 5), BACKGROUND);
        let png = image.to_png().unwrap();
        assert_eq!(&png[1..4], b"PNG");
        let again = render(&camera, &[(&points, &normals)], radius, Colouring::Shaded);
        assert_eq!(again, image, "deterministic");
    }

    #[test]
    fn values_are_coloured_through_the_map() {
        let points = plane(40);
        let normals = vec![[0.0, 0.0, 1.0]; points.len()];
        let values: Vec<f64> = points.iter().map(|p| p[0]).collect();
        let camera = Camera::fit(&[&points], 100, 100).unwrap();
        let image = render(
            &camera,
            &[(&points, &normals)],
            2,
            Colouring::Value {
                values: &values,
                max: 1.0,
            },
        );
        let left = image.pixel(8, 50);
        let right = image.pixel(91, 50);
        assert_ne!(left, right);
        // Purple on the left (low), yellow on the right (high).
        assert!(left[2] > left[1], "{left:?}");
        assert!(right[1] > right[2], "{right:?}");
        assert_eq!(colour_map(f64::NAN), colour_map(0.0));
        assert_eq!(colour_map(2.0), [253, 231, 37]);
    }

    #[test]
    fn degenerate_inputs_do_not_panic() {
        assert!(Camera::fit(&[], 10, 10).is_none());
        assert!(Camera::fit(&[&[[f64::NAN; 3]]], 10, 10).is_none());
        let one = [[1.0, 2.0, 3.0]];
        let camera = Camera::fit(&[&one], 10, 10).unwrap();
        let (normals, spacing) = shading_normals(&one);
        assert_eq!(spacing, 0.0);
        let image = render(&camera, &[(&one, &normals)], 1, Colouring::Shaded);
        assert!(image.coverage(BACKGROUND) > 0.0);
        assert_eq!(shading_normals(&[]).0.len(), 0);
    }
}
