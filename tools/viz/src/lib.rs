//! Pictures a person would rather look at than read: the camera image with the belief drawn on
//! it, in the style of the paper's figures.
//!
//! * [`camera_image`]: an organized cloud as an RGB image (no-return pixels dark grey).
//! * [`draw_patches`]: every patch filled with its own colour blended over the image, and the
//!   most likely composition outlined (Fig. 11).
//! * [`draw_belief`]: the object hypotheses of one particle outlined, one colour each
//!   (Fig. 13).
//! * [`draw_composition`]: one composition's hypotheses filled and outlined.
//! * [`draw_connections`]: the possible direct connections between patches, coloured by their
//!   pair probability ([`probability_colour`], [`probability_legend`]).
//! * [`draw_patch_ids`] / [`draw_hypothesis_ids`]: small numbers; [`text`]: captions (a
//!   built-in 3x5 pixel font).
//! * [`Zoom`]: every drawing is made on the workspace's part of the image, cropped and enlarged
//!   (or on the whole image with [`Zoom::identity`]); ids and lines are drawn at the enlarged
//!   size, so they stay sharp and legible.
//! * [`draw_grasp`]: the black finger line and the two fingers of a top grasp (Fig. 7).
//! * [`hstack`], [`vstack`], [`save_png`].
//! * [`synthetic::RectBelief`]: a belief made of pixel rectangles, for pictures and tests
//!   without a perception run.
//!
//! Drawing never panics on bad input: a view whose pixel indices fall outside the image, a
//! grasp that projects far outside it or behind the camera -- everything is clipped or skipped.

pub mod synthetic;
pub mod text;
pub mod zoom;

/// The picture type of every drawing (re-exported so that callers need not depend on `image`).
pub use image::{Rgb, RgbImage};
pub use text::{draw_number, draw_text, with_caption, wrap_items};
pub use zoom::Zoom;

use jumble_types::belief::BeliefView;
use jumble_types::messages::Grasp;
use jumble_types::{Intrinsics, PointXYZRGB, Pose};
use std::path::{Path, PathBuf};

/// Colour of pixels without a depth return.
pub const NO_RETURN: Rgb<u8> = Rgb([40, 40, 40]);

/// Opacity of the patch fill in [`draw_patches`].
pub const PATCH_ALPHA: f32 = 0.55;

/// Font scale of the ids written on patches and hypotheses (3x5 cells of this many pixels).
pub const ID_SCALE: u32 = 2;

#[derive(Debug, thiserror::Error)]
pub enum VizError {
    #[error("{got} points for a {width} x {height} image (want {want})")]
    PointCount {
        got: usize,
        width: u32,
        height: u32,
        want: usize,
    },
    #[error(
        "the image is {image_width} x {image_height} but the belief is for a \
         {view_width} x {view_height} camera image"
    )]
    SizeMismatch {
        image_width: u32,
        image_height: u32,
        view_width: u32,
        view_height: u32,
    },
    #[error("the picture is {width} x {height} but the zoom makes {zoom_width} x {zoom_height}")]
    ZoomMismatch {
        width: u32,
        height: u32,
        zoom_width: u32,
        zoom_height: u32,
    },
    #[error("{got} hypothesis labels for {patches} patches")]
    LabelCount { got: usize, patches: usize },
    #[error("particle {particle} does not exist (the belief has {count})")]
    NoSuchParticle { particle: usize, count: usize },
    #[error("{}: cannot write PNG: {source}", path.display())]
    Save {
        path: PathBuf,
        source: image::ImageError,
    },
}

/// The `i`-th of a sequence of distinct, saturated colours: a hand-picked dozen that tell apart
/// well, then golden-ratio hue steps. The first ones avoid the red, green and blue of the task
/// objects so that outlines stand out on them.
pub fn palette(i: usize) -> Rgb<u8> {
    const FIRST: [[u8; 3]; 12] = [
        [255, 225, 25],
        [70, 240, 240],
        [240, 50, 230],
        [245, 130, 48],
        [210, 245, 60],
        [250, 190, 212],
        [0, 130, 200],
        [230, 25, 75],
        [60, 180, 75],
        [145, 30, 180],
        [170, 110, 40],
        [0, 128, 128],
    ];
    if let Some(c) = FIRST.get(i) {
        return Rgb(*c);
    }
    let hue = (i as f32 * 0.618_034).fract() * 6.0;
    let x = 1.0 - (hue % 2.0 - 1.0).abs();
    let (r, g, b) = match hue as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    let v = 0.9 * 255.0;
    Rgb([(r * v) as u8, (g * v) as u8, (b * v) as u8])
}

/// An organized cloud (`width * height` points, row-major) as an image, [`NO_RETURN`] grey
/// where the sensor saw nothing (the background of every panel).
pub fn camera_image(width: u32, height: u32, points: &[PointXYZRGB]) -> Result<RgbImage, VizError> {
    camera_image_on(width, height, points, NO_RETURN)
}

/// [`camera_image`] with `no_return` where the sensor saw nothing (black for the plain camera
/// image a person compares with the sensor's own viewer).
pub fn camera_image_on(
    width: u32,
    height: u32,
    points: &[PointXYZRGB],
    no_return: Rgb<u8>,
) -> Result<RgbImage, VizError> {
    let want = width as usize * height as usize;
    if points.len() != want {
        return Err(VizError::PointCount {
            got: points.len(),
            width,
            height,
            want,
        });
    }
    let mut img = RgbImage::new(width, height);
    for (pixel, p) in img.pixels_mut().zip(points) {
        *pixel = if p.is_valid() {
            Rgb([p.rgba[0], p.rgba[1], p.rgba[2]])
        } else {
            no_return
        };
    }
    Ok(img)
}

/// Checks that `view` is a belief of the zoom's native image and `img` the zoomed picture.
fn check_size(img: &RgbImage, view: &BeliefView, zoom: &Zoom) -> Result<(), VizError> {
    let (w, h) = (view.header.width, view.header.height);
    if (zoom.native_width, zoom.native_height) != (w, h) {
        return Err(VizError::SizeMismatch {
            image_width: zoom.native_width,
            image_height: zoom.native_height,
            view_width: w,
            view_height: h,
        });
    }
    let (zw, zh) = zoom.size();
    if img.dimensions() != (zw, zh) {
        return Err(VizError::ZoomMismatch {
            width: img.width(),
            height: img.height(),
            zoom_width: zw,
            zoom_height: zh,
        });
    }
    Ok(())
}

const NONE: u32 = u32::MAX;

/// Per-pixel owner (`NONE` where no patch point is): `owner(patch index)` for every point of
/// every patch. Out-of-range point ranges and pixel indices are skipped.
fn owner_image(view: &BeliefView, n_pixels: usize, owner: impl Fn(usize) -> u32) -> Vec<u32> {
    let mut owners = vec![NONE; n_pixels];
    for (i, patch) in view.patches.iter().enumerate() {
        let start = patch.point_start as usize;
        let end = start.saturating_add(patch.point_count as usize);
        let id = owner(i);
        for point in view.points.get(start..end).unwrap_or(&[]) {
            if let Some(slot) = owners.get_mut(point.pixel as usize) {
                *slot = id;
            }
        }
    }
    owners
}

/// [`owner_image`] cropped and enlarged as the picture is.
fn zoomed_owners(view: &BeliefView, zoom: &Zoom, owner: impl Fn(usize) -> u32) -> Vec<u32> {
    let n_pixels = zoom.native_width as usize * zoom.native_height as usize;
    zoom.map(&owner_image(view, n_pixels, owner), NONE)
}

/// Hypothesis labels of particle `k`, checked against the view (never panics).
fn particle_labels<'a>(view: &BeliefView<'a>, particle: usize) -> Result<&'a [u16], VizError> {
    let n = view.patches.len();
    let count = view.particles.len();
    let no_such = VizError::NoSuchParticle { particle, count };
    if particle >= count {
        return Err(no_such);
    }
    particle
        .checked_mul(n)
        .and_then(|start| view.labels.get(start..start.checked_add(n)?))
        .ok_or(no_such)
}

/// Per-pixel hypothesis of `labels` (one per patch) in the zoomed picture.
fn composition_owners(
    view: &BeliefView,
    labels: &[u16],
    zoom: &Zoom,
) -> Result<Vec<u32>, VizError> {
    if labels.len() != view.patches.len() {
        return Err(VizError::LabelCount {
            got: labels.len(),
            patches: view.patches.len(),
        });
    }
    Ok(zoomed_owners(view, zoom, |i| u32::from(labels[i])))
}

/// Pixels of a region whose 4-neighbourhood leaves the region, thickened by one pixel inwards
/// (so the outline is 2 px thick and lies entirely inside its own region: two touching
/// regions show both colours side by side). Neighbours outside the image do not count: the
/// image edge is not an object border.
fn outline_mask(owners: &[u32], width: usize, height: usize) -> Vec<bool> {
    let differs = |a: usize, b: usize| owners[a] != owners[b];
    let neighbours = |i: usize| {
        let (u, v) = (i % width, i / width);
        [
            (u > 0).then(|| i - 1),
            (u + 1 < width).then(|| i + 1),
            (v > 0).then(|| i - width),
            (v + 1 < height).then(|| i + width),
        ]
        .into_iter()
        .flatten()
    };
    let ring: Vec<bool> = (0..owners.len())
        .map(|i| owners[i] != NONE && neighbours(i).any(|j| differs(i, j)))
        .collect();
    (0..owners.len())
        .map(|i| ring[i] || (owners[i] != NONE && neighbours(i).any(|j| ring[j] && !differs(i, j))))
        .collect()
}

fn draw_outlines(img: &mut RgbImage, owners: &[u32], colour: impl Fn(u32) -> Rgb<u8>) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mask = outline_mask(owners, w, h);
    for (i, pixel) in img.pixels_mut().enumerate() {
        if mask[i] {
            *pixel = colour(owners[i]);
        }
    }
}

/// Outline every object hypothesis of `particle`, one [`palette`] colour per hypothesis.
pub fn draw_belief(
    img: &mut RgbImage,
    view: &BeliefView,
    particle: usize,
    zoom: &Zoom,
) -> Result<(), VizError> {
    check_size(img, view, zoom)?;
    let owners = composition_owners(view, particle_labels(view, particle)?, zoom)?;
    draw_outlines(img, &owners, |h| palette(h as usize));
    Ok(())
}

/// One composition (`labels`: the hypothesis of every patch): each hypothesis filled with its
/// [`palette`] colour blended over the picture, and outlined in it.
pub fn draw_composition(
    img: &mut RgbImage,
    view: &BeliefView,
    labels: &[u16],
    zoom: &Zoom,
) -> Result<(), VizError> {
    check_size(img, view, zoom)?;
    let owners = composition_owners(view, labels, zoom)?;
    for (pixel, &owner) in img.pixels_mut().zip(&owners) {
        if owner != NONE {
            *pixel = blend(*pixel, palette(owner as usize), PATCH_ALPHA);
        }
    }
    draw_outlines(img, &owners, |h| palette(h as usize));
    Ok(())
}

fn blend(under: Rgb<u8>, over: Rgb<u8>, alpha: f32) -> Rgb<u8> {
    let mix = |a: u8, b: u8| (a as f32 * (1.0 - alpha) + b as f32 * alpha).round() as u8;
    Rgb([
        mix(under[0], over[0]),
        mix(under[1], over[1]),
        mix(under[2], over[2]),
    ])
}

/// Fill every patch with its own colour blended over the image, and outline the most likely
/// composition (`header.best_particle`) in white.
pub fn draw_patches(img: &mut RgbImage, view: &BeliefView, zoom: &Zoom) -> Result<(), VizError> {
    check_size(img, view, zoom)?;
    // Resolve the best composition first so that a bad view leaves the image untouched.
    let best_owners = if view.particles.is_empty() {
        None
    } else {
        let labels = particle_labels(view, view.header.best_particle as usize)?;
        Some(composition_owners(view, labels, zoom)?)
    };
    let patch_owners = zoomed_owners(view, zoom, |i| i as u32);
    for (pixel, &owner) in img.pixels_mut().zip(&patch_owners) {
        if owner != NONE {
            // Offset into the palette so patch colours differ from hypothesis colours.
            *pixel = blend(*pixel, palette(owner as usize + 3), PATCH_ALPHA);
        }
    }
    if let Some(owners) = best_owners {
        draw_outlines(img, &owners, |_| Rgb([255, 255, 255]));
    }
    Ok(())
}

/// The colour of a pair probability: blue (0, surely two objects) through magenta to red (1,
/// surely one object).
pub fn probability_colour(p: f32) -> Rgb<u8> {
    let p = if p.is_finite() {
        p.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let low = [40.0, 110.0, 255.0];
    let high = [255.0, 40.0, 40.0];
    let mix = |k: usize| (low[k] + (high[k] - low[k]) * p).round() as u8;
    Rgb([mix(0), mix(1), mix(2)])
}

/// A bar of [`probability_colour`] from 0 (left) to 1 (right), with its scale written below.
pub fn probability_legend(width: u32, scale: u32) -> RgbImage {
    let bar_h = 6 * scale.max(1);
    let mut bar = RgbImage::from_fn(width.max(2), bar_h, |x, _| {
        probability_colour(x as f32 / (width.max(2) - 1) as f32)
    });
    let (_, text_h) = text::text_size("", scale);
    bar = vstack(
        &bar,
        &RgbImage::from_pixel(bar.width(), text_h, Rgb([0, 0, 0])),
    );
    let right = "1 SAME";
    let (right_w, _) = text::text_size(right, scale);
    text::draw_text(&mut bar, "0 APART", 0, i64::from(bar_h), scale);
    let right_x = i64::from(bar.width()) - i64::from(right_w);
    text::draw_text(&mut bar, right, right_x, i64::from(bar_h), scale);
    bar
}

/// Half-widths (pixels) of a connection's black rim and coloured core.
const CONNECTION_RIM: f64 = 3.0;
const CONNECTION_CORE: f64 = 2.0;

/// The possible direct connections (`view.edges`) as lines between the patches' label
/// positions, coloured by the pair probability ([`probability_colour`]); the likelier ones are
/// drawn last, on top. Edges naming a patch that does not exist are skipped.
pub fn draw_connections(
    img: &mut RgbImage,
    view: &BeliefView,
    zoom: &Zoom,
) -> Result<(), VizError> {
    check_size(img, view, zoom)?;
    let n = view.patches.len();
    let owners = zoomed_owners(view, zoom, |i| i as u32);
    let at = label_positions(&owners, img.width() as usize, n);
    type Line = (f32, (i64, i64), (i64, i64));
    let mut lines: Vec<Line> = view
        .edges
        .iter()
        .filter_map(|e| {
            let (a, b) = (usize::from(e.a), usize::from(e.b));
            if a == b || a >= n || b >= n {
                return None;
            }
            let p = *view.pairs.get(jumble_types::belief::pair_index(n, a, b))?;
            Some((p, (*at.get(a)?)?, (*at.get(b)?)?))
        })
        .collect();
    lines.sort_by(|x, y| x.0.total_cmp(&y.0));
    for (p, a, b) in lines {
        let (a, b) = ((a.0 as f64, a.1 as f64), (b.0 as f64, b.1 as f64));
        let (ex, ey) = (b.0 - a.0, b.1 - a.1);
        let len = (ex * ex + ey * ey).sqrt();
        if len < 1e-9 {
            continue;
        }
        let d = (ex / len, ey / len);
        let mid = ((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0);
        fill_oriented_rect(img, mid, d, len / 2.0, CONNECTION_RIM, Rgb([0, 0, 0]));
        fill_oriented_rect(
            img,
            mid,
            d,
            len / 2.0,
            CONNECTION_CORE,
            probability_colour(p),
        );
    }
    Ok(())
}

/// Where to write each owner id `0..count`: the owned pixel nearest to the owner's mean pixel
/// (so the number sits on the object even when the region is not convex or not connected);
/// None when it owns no pixel.
fn label_positions(owners: &[u32], width: usize, count: usize) -> Vec<Option<(i64, i64)>> {
    let mut sums = vec![(0u64, 0u64, 0u64); count];
    for (i, &owner) in owners.iter().enumerate() {
        if let Some(s) = sums.get_mut(owner as usize) {
            s.0 += (i % width) as u64;
            s.1 += (i / width) as u64;
            s.2 += 1;
        }
    }
    let means: Vec<Option<(i64, i64)>> = sums
        .into_iter()
        .map(|(x, y, n)| (n > 0).then(|| ((x / n) as i64, (y / n) as i64)))
        .collect();
    let mut best: Vec<Option<((i64, i64), i64)>> = vec![None; count];
    for (i, &owner) in owners.iter().enumerate() {
        let o = owner as usize;
        if let (Some(Some(mean)), Some(slot)) = (means.get(o), best.get_mut(o)) {
            let p = ((i % width) as i64, (i / width) as i64);
            let d = (p.0 - mean.0).pow(2) + (p.1 - mean.1).pow(2);
            if slot.is_none_or(|(_, best_d)| d < best_d) {
                *slot = Some((p, d));
            }
        }
    }
    best.into_iter().map(|b| b.map(|(p, _)| p)).collect()
}

/// Write each patch's index on the patch, near its centroid.
pub fn draw_patch_ids(img: &mut RgbImage, view: &BeliefView, zoom: &Zoom) -> Result<(), VizError> {
    check_size(img, view, zoom)?;
    let owners = zoomed_owners(view, zoom, |i| i as u32);
    let w = img.width() as usize;
    for (id, c) in label_positions(&owners, w, view.patches.len())
        .into_iter()
        .enumerate()
    {
        if let Some((x, y)) = c {
            draw_number(img, id as u32, x, y, ID_SCALE);
        }
    }
    Ok(())
}

/// Write each hypothesis index of `particle` on the hypothesis, near its centroid.
pub fn draw_hypothesis_ids(
    img: &mut RgbImage,
    view: &BeliefView,
    particle: usize,
    zoom: &Zoom,
) -> Result<(), VizError> {
    check_size(img, view, zoom)?;
    let owners = composition_owners(view, particle_labels(view, particle)?, zoom)?;
    let count = usize::from(view.particles[particle].n_hypotheses);
    let w = img.width() as usize;
    for (id, c) in label_positions(&owners, w, count).into_iter().enumerate() {
        if let Some((x, y)) = c {
            draw_number(img, id as u32, x, y, ID_SCALE);
        }
    }
    Ok(())
}

/// Pixel positions (u right, v down) of a drawn grasp.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GraspPixels {
    /// Contact point at `centre - width/2 * (cos yaw, sin yaw, 0)`.
    pub finger_a: (f32, f32),
    /// Contact point at `centre + width/2 * (cos yaw, sin yaw, 0)`.
    pub finger_b: (f32, f32),
    pub centre: (f32, f32),
}

/// Half-thickness of the finger line, pixels.
const GRASP_LINE_HALF_WIDTH: f64 = 1.5;
/// Finger rectangles: half-length across the closing direction and thickness along it.
const FINGER_HALF_LENGTH: f64 = 9.0;
const FINGER_THICKNESS: f64 = 6.0;

/// Fill every pixel whose centre lies in the rectangle with centre `c`, unit axis `d` (half
/// extent `half_d`) and its perpendicular (half extent `half_n`); only the part inside the
/// image is visited.
fn fill_oriented_rect(
    img: &mut RgbImage,
    c: (f64, f64),
    d: (f64, f64),
    half_d: f64,
    half_n: f64,
    colour: Rgb<u8>,
) {
    let n = (-d.1, d.0);
    let reach = half_d + half_n;
    let (w, h) = (img.width() as f64, img.height() as f64);
    let x_lo = (c.0 - reach).floor().max(0.0);
    let x_hi = (c.0 + reach).ceil().min(w - 1.0);
    let y_lo = (c.1 - reach).floor().max(0.0);
    let y_hi = (c.1 + reach).ceil().min(h - 1.0);
    if !(x_lo <= x_hi && y_lo <= y_hi) {
        return; // Entirely off-image (or NaN).
    }
    for y in y_lo as u32..=y_hi as u32 {
        for x in x_lo as u32..=x_hi as u32 {
            let (px, py) = (x as f64 - c.0, y as f64 - c.1);
            if (px * d.0 + py * d.1).abs() <= half_d && (px * n.0 + py * n.1).abs() <= half_n {
                img.put_pixel(x, y, colour);
            }
        }
    }
}

/// Draw a grasp as in Fig. 7: a black line between the two finger tips, a small rectangle for
/// each finger just outside its contact point, and a dot at the centre.
///
/// The finger tips are `centre +- width/2 * (cos yaw, sin yaw, 0)` (world frame), projected
/// with `world_from_camera.inverse()` and the pinhole `intrinsics` (camera z forward, x right,
/// y down). Everything is clipped to the image. Returns the projected pixels, or `None` (and
/// draws nothing) when a point is behind the camera or an input is not finite.
pub fn draw_grasp(
    img: &mut RgbImage,
    grasp: &Grasp,
    intrinsics: &Intrinsics,
    world_from_camera: &Pose,
) -> Option<GraspPixels> {
    let camera_from_world = world_from_camera.inverse();
    let half = grasp.width / 2.0;
    let (dx, dy) = (grasp.yaw.cos() * half, grasp.yaw.sin() * half);
    let [x, y, z] = grasp.centre;
    let project = |p: [f32; 3]| {
        let (u, v) = intrinsics.project(camera_from_world.transform_point(p))?;
        (u.is_finite() && v.is_finite()).then_some((u, v))
    };
    let pixels = GraspPixels {
        finger_a: project([x - dx, y - dy, z])?,
        finger_b: project([x + dx, y + dy, z])?,
        centre: project(grasp.centre)?,
    };
    let a = (pixels.finger_a.0 as f64, pixels.finger_a.1 as f64);
    let b = (pixels.finger_b.0 as f64, pixels.finger_b.1 as f64);
    let c = (pixels.centre.0 as f64, pixels.centre.1 as f64);
    let (ex, ey) = (b.0 - a.0, b.1 - a.1);
    let len = (ex * ex + ey * ey).sqrt();
    // A zero-width grasp seen from above still has a closing direction: use the yaw seen in
    // the image (approximately; only for drawing).
    let d = if len > 1e-6 {
        (ex / len, ey / len)
    } else {
        (grasp.yaw.cos() as f64, grasp.yaw.sin() as f64)
    };
    let black = Rgb([0, 0, 0]);
    let white = Rgb([255, 255, 255]);
    // The finger line: a rectangle along the segment.
    let mid = ((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0);
    fill_oriented_rect(img, mid, d, len / 2.0, GRASP_LINE_HALF_WIDTH, black);
    // Each finger sits outside its contact point; a white rim keeps it visible on black.
    for (tip, sign) in [(a, -1.0), (b, 1.0)] {
        let centre = (
            tip.0 + sign * d.0 * FINGER_THICKNESS / 2.0,
            tip.1 + sign * d.1 * FINGER_THICKNESS / 2.0,
        );
        let rim = 1.0;
        fill_oriented_rect(
            img,
            centre,
            d,
            FINGER_THICKNESS / 2.0 + rim,
            FINGER_HALF_LENGTH + rim,
            white,
        );
        fill_oriented_rect(
            img,
            centre,
            d,
            FINGER_THICKNESS / 2.0,
            FINGER_HALF_LENGTH,
            black,
        );
    }
    fill_oriented_rect(img, c, d, 2.5, 2.5, white);
    Some(pixels)
}

/// `a` and `b` side by side (top-aligned); the shorter one is padded with [`NO_RETURN`] grey.
pub fn hstack(a: &RgbImage, b: &RgbImage) -> RgbImage {
    let width = a.width().saturating_add(b.width());
    let height = a.height().max(b.height());
    let mut out = RgbImage::from_pixel(width, height, NO_RETURN);
    image::imageops::replace(&mut out, a, 0, 0);
    image::imageops::replace(&mut out, b, i64::from(a.width()), 0);
    out
}

/// `a` above `b` (left-aligned); the narrower one is padded with [`NO_RETURN`] grey.
pub fn vstack(a: &RgbImage, b: &RgbImage) -> RgbImage {
    let width = a.width().max(b.width());
    let height = a.height().saturating_add(b.height());
    let mut out = RgbImage::from_pixel(width, height, NO_RETURN);
    image::imageops::replace(&mut out, a, 0, 0);
    image::imageops::replace(&mut out, b, 0, i64::from(a.height()));
    out
}

/// Write `img` as a PNG at `path`.
pub fn save_png(img: &RgbImage, path: impl AsRef<Path>) -> Result<(), VizError> {
    let path = path.as_ref();
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|source| VizError::Save {
            path: path.to_path_buf(),
            source,
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::RectBelief;
    use jumble_types::belief::EdgeRecord;

    const GREY: Rgb<u8> = Rgb([128, 128, 128]);

    fn whole(view: &BeliefView) -> Zoom {
        Zoom::identity(view.header.width, view.header.height)
    }

    /// Left block = patch 0, right block split into top (1) and bottom (2).
    fn two_blocks(compositions: &[&[u16]]) -> RectBelief {
        RectBelief::new(
            20,
            10,
            &[(0, 0, 10, 10), (10, 0, 20, 5), (10, 5, 20, 10)],
            compositions,
        )
    }

    #[test]
    fn camera_image_shows_colours_and_no_returns() {
        let mut points = vec![PointXYZRGB::INVALID; 6];
        points[4] = PointXYZRGB {
            x: 0.0,
            y: 0.0,
            z: 1.0,
            rgba: [200, 10, 20, 255],
        };
        let img = camera_image(3, 2, &points).unwrap();
        assert_eq!(img.dimensions(), (3, 2));
        assert_eq!(*img.get_pixel(1, 1), Rgb([200, 10, 20]));
        assert_eq!(*img.get_pixel(0, 0), NO_RETURN);
        let black = camera_image_on(3, 2, &points, Rgb([0, 0, 0])).unwrap();
        assert_eq!(*black.get_pixel(1, 1), Rgb([200, 10, 20]));
        assert_eq!(*black.get_pixel(2, 0), Rgb([0, 0, 0]));
        let e = camera_image(4, 2, &points).unwrap_err().to_string();
        assert_eq!(e, "6 points for a 4 x 2 image (want 8)");
    }

    #[test]
    fn outlines_only_on_hypothesis_borders() {
        // Particle 0: left = hypothesis 0, right two patches = hypothesis 1.
        let s = two_blocks(&[&[0, 1, 1], &[0, 1, 2]]);
        let mut img = RgbImage::from_pixel(20, 10, GREY);
        draw_belief(&mut img, &s.view(), 0, &whole(&s.view())).unwrap();
        for (u, v, pixel) in img.enumerate_pixels() {
            let want = match u {
                8 | 9 => palette(0),
                10 | 11 => palette(1),
                _ => GREY,
            };
            assert_eq!(*pixel, want, "pixel ({u}, {v})");
        }
        // Particle 1 splits the right block: its horizontal border appears too, 2 px per side.
        let mut img = RgbImage::from_pixel(20, 10, GREY);
        draw_belief(&mut img, &s.view(), 1, &whole(&s.view())).unwrap();
        for v in 0..10 {
            let want = match v {
                3 | 4 => palette(1),
                5 | 6 => palette(2),
                _ => GREY,
            };
            assert_eq!(*img.get_pixel(15, v), want, "pixel (15, {v})");
        }
        assert_eq!(*img.get_pixel(9, 4), palette(0));
        assert_eq!(*img.get_pixel(3, 4), GREY);
    }

    #[test]
    fn unlabelled_pixels_border_counts_but_image_edge_does_not() {
        // One patch in the middle of empty pixels: a closed 2-px outline inside it.
        let s = RectBelief::new(12, 12, &[(3, 3, 9, 9)], &[&[0]]);
        let mut img = RgbImage::from_pixel(12, 12, GREY);
        draw_belief(&mut img, &s.view(), 0, &whole(&s.view())).unwrap();
        for (u, v, pixel) in img.enumerate_pixels() {
            let inside = (3..9).contains(&u) && (3..9).contains(&v);
            let interior = (5..7).contains(&u) && (5..7).contains(&v);
            let want = if inside && !interior {
                palette(0)
            } else {
                GREY
            };
            assert_eq!(*pixel, want, "pixel ({u}, {v})");
        }
        // A patch covering the whole image has no border at all.
        let s = RectBelief::new(6, 4, &[(0, 0, 6, 4)], &[&[0]]);
        let mut img = RgbImage::from_pixel(6, 4, GREY);
        draw_belief(&mut img, &s.view(), 0, &whole(&s.view())).unwrap();
        assert!(img.pixels().all(|p| *p == GREY));
    }

    #[test]
    fn patches_are_filled_and_best_composition_outlined() {
        let mut s = two_blocks(&[&[0, 1, 2], &[0, 1, 1]]);
        s.header.best_particle = 1;
        let mut img = RgbImage::from_pixel(20, 10, GREY);
        draw_patches(&mut img, &s.view(), &whole(&s.view())).unwrap();
        let white = Rgb([255, 255, 255]);
        // Interior of patch 1 and 2: blended fill, distinct; border between them not outlined
        // (same hypothesis in the best particle).
        let p1 = *img.get_pixel(15, 4);
        let p2 = *img.get_pixel(15, 5);
        assert_ne!(p1, p2);
        assert_eq!(p1, blend(GREY, palette(4), PATCH_ALPHA));
        assert_ne!(p1, white);
        // The border between hypotheses 0 and 1 is white on both sides.
        for u in 8..12 {
            assert_eq!(*img.get_pixel(u, 7), white, "pixel ({u}, 7)");
        }
        assert_eq!(*img.get_pixel(3, 3), blend(GREY, palette(3), PATCH_ALPHA));
    }

    #[test]
    fn bad_requests_are_errors_not_panics() {
        let s = two_blocks(&[&[0, 1, 1]]);
        let mut small = RgbImage::new(10, 10);
        let e = draw_belief(&mut small, &s.view(), 0, &whole(&s.view()))
            .unwrap_err()
            .to_string();
        assert_eq!(e, "the picture is 10 x 10 but the zoom makes 20 x 10");
        let e = draw_belief(&mut small, &s.view(), 0, &Zoom::identity(10, 10))
            .unwrap_err()
            .to_string();
        assert!(e.contains("10 x 10 but the belief is for a 20 x 10"), "{e}");
        let mut img = RgbImage::new(20, 10);
        let e = draw_belief(&mut img, &s.view(), 3, &whole(&s.view()))
            .unwrap_err()
            .to_string();
        assert_eq!(e, "particle 3 does not exist (the belief has 1)");
        assert!(draw_hypothesis_ids(&mut img, &s.view(), 1, &whole(&s.view())).is_err());

        // A corrupt (unvalidated) view: pixels and point ranges out of bounds, short labels.
        let mut s = two_blocks(&[&[0, 1, 1]]);
        s.points[0].pixel = 1_000_000;
        s.patches[2].point_count = 10_000;
        s.patches[1].point_start = u32::MAX;
        draw_belief(&mut img, &s.view(), 0, &whole(&s.view())).unwrap();
        draw_patches(&mut img, &s.view(), &whole(&s.view())).unwrap();
        draw_patch_ids(&mut img, &s.view(), &whole(&s.view())).unwrap();
        s.labels.pop();
        assert!(draw_belief(&mut img, &s.view(), 0, &whole(&s.view())).is_err());
        // A best particle out of range: an error, and nothing drawn.
        let mut s = two_blocks(&[&[0, 1, 1]]);
        s.header.best_particle = 5;
        let mut img = RgbImage::from_pixel(20, 10, GREY);
        assert!(draw_patches(&mut img, &s.view(), &whole(&s.view())).is_err());
        assert!(img.pixels().all(|p| *p == GREY));
    }

    #[test]
    fn a_composition_is_filled_and_outlined_per_hypothesis() {
        let s = two_blocks(&[&[0, 1, 2]]);
        let mut img = RgbImage::from_pixel(20, 10, GREY);
        draw_composition(&mut img, &s.view(), &[0, 1, 1], &whole(&s.view())).unwrap();
        assert_eq!(*img.get_pixel(4, 4), blend(GREY, palette(0), PATCH_ALPHA));
        assert_eq!(*img.get_pixel(15, 4), blend(GREY, palette(1), PATCH_ALPHA));
        // Patches 1 and 2 are one object: no border between them, one with patch 0.
        assert_eq!(*img.get_pixel(15, 5), *img.get_pixel(15, 4));
        assert_eq!(*img.get_pixel(10, 4), palette(1));
        assert_eq!(*img.get_pixel(9, 4), palette(0));
        let e = draw_composition(&mut img, &s.view(), &[0, 1], &whole(&s.view()));
        assert_eq!(
            e.unwrap_err().to_string(),
            "2 hypothesis labels for 3 patches"
        );
    }

    #[test]
    fn connections_join_patches_in_the_colour_of_their_probability() {
        let s = two_blocks(&[&[0, 1, 2]]);
        // Pairs (0, 1), (0, 2), (1, 2); an edge to a patch that does not exist is skipped.
        let pairs = [0.9, 0.5, 0.1];
        let edges = [
            EdgeRecord { a: 0, b: 1 },
            EdgeRecord { a: 1, b: 2 },
            EdgeRecord { a: 1, b: 7 },
        ];
        let mut view = s.view();
        view.pairs = &pairs;
        view.edges = &edges;
        let mut img = RgbImage::from_pixel(20, 10, GREY);
        draw_connections(&mut img, &view, &whole(&view)).unwrap();
        // From patch 0's label position (4, 4) to patch 1's (14, 2), and down to (14, 7).
        assert_eq!(*img.get_pixel(9, 3), probability_colour(0.9));
        assert_eq!(*img.get_pixel(14, 6), probability_colour(0.1));
        assert_eq!(*img.get_pixel(2, 9), GREY);
        assert_ne!(probability_colour(0.0), probability_colour(1.0));
        assert_eq!(probability_colour(f32::NAN), probability_colour(0.0));
        let legend = probability_legend(100, 1);
        assert_eq!(*legend.get_pixel(0, 0), probability_colour(0.0));
        assert_eq!(*legend.get_pixel(99, 0), probability_colour(1.0));
    }

    fn synthetic_camera() -> (Intrinsics, RgbImage) {
        (Intrinsics::KINECT_V1, RgbImage::from_pixel(640, 480, GREY))
    }

    #[test]
    fn grasp_line_lands_on_expected_pixels() {
        let (k, mut img) = synthetic_camera();
        // Camera 1 m above the table looking straight down: camera x = world x,
        // camera y = -world y, camera z = -world z.
        let world_from_camera = Pose::from_rotation_translation(
            [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
            [0.0, 0.0, 1.0],
        );
        // Closing along world y (yaw 90 degrees), 0.2 m wide, centre 0.1 m right of the axis.
        let grasp = Grasp {
            centre: [0.1, 0.0, 0.0],
            yaw: std::f32::consts::FRAC_PI_2,
            width: 0.2,
            grasp_z: 0.0,
        };
        let px = draw_grasp(&mut img, &grasp, &k, &world_from_camera).unwrap();
        let close =
            |a: (f32, f32), b: (f32, f32)| (a.0 - b.0).abs() < 1e-3 && (a.1 - b.1).abs() < 1e-3;
        let u = 319.5 + 52.5;
        assert!(close(px.centre, (u, 239.5)), "{px:?}");
        // World -y is image down (+v).
        assert!(close(px.finger_a, (u, 239.5 + 52.5)), "{px:?}");
        assert!(close(px.finger_b, (u, 239.5 - 52.5)), "{px:?}");
        let black = Rgb([0, 0, 0]);
        // On the line between the tips (away from the centre dot).
        for v in [200, 220, 260, 280] {
            assert_eq!(*img.get_pixel(372, v), black, "line at (372, {v})");
        }
        // Beside the line: untouched.
        assert_eq!(*img.get_pixel(378, 220), GREY);
        assert_eq!(*img.get_pixel(366, 220), GREY);
        // The fingers extend across the closing direction just outside the tips.
        assert_eq!(*img.get_pixel(372 + 7, 239 + 52 + 3), black);
        assert_eq!(*img.get_pixel(372 - 7, 239 - 52 - 2), black);
        // Centre dot.
        assert_eq!(*img.get_pixel(372, 240), Rgb([255, 255, 255]));
        // Nothing far away was touched.
        assert_eq!(*img.get_pixel(100, 100), GREY);
    }

    #[test]
    fn drawing_off_image_does_not_panic() {
        let (k, mut img) = synthetic_camera();
        let far = Grasp {
            centre: [50.0, -30.0, 1.0],
            yaw: 0.3,
            width: 1e6,
            grasp_z: 1.0,
        };
        // In front of the camera but projecting far outside: drawn (clipped), returns pixels.
        assert!(draw_grasp(&mut img, &far, &k, &Pose::IDENTITY).is_some());
        let behind = Grasp {
            centre: [0.0, 0.0, -1.0],
            ..far
        };
        assert!(draw_grasp(&mut img, &behind, &k, &Pose::IDENTITY).is_none());
        let nan = Grasp {
            centre: [f32::NAN, 0.0, 1.0],
            ..far
        };
        assert!(draw_grasp(&mut img, &nan, &k, &Pose::IDENTITY).is_none());
        let near_plane = Grasp {
            centre: [0.1, 0.0, 1e-30],
            width: 0.0,
            ..far
        };
        draw_grasp(&mut img, &near_plane, &k, &Pose::IDENTITY);
        draw_number(&mut img, 12345, -3, -2, 3);
        draw_number(&mut img, 7, 10_000, 479, 1);
        let mut tiny = RgbImage::new(1, 1);
        draw_grasp(&mut tiny, &far, &k, &Pose::IDENTITY);
        let mut empty = RgbImage::new(0, 0);
        draw_grasp(&mut empty, &far, &k, &Pose::IDENTITY);
        draw_number(&mut empty, 3, 0, 0, 1);
    }

    #[test]
    fn ids_sit_on_their_region() {
        // Hypothesis 0 is two separate blocks: its mean pixel (9, 4) is outside it.
        let s = RectBelief::new(40, 10, &[(0, 0, 4, 10), (36, 0, 40, 10)], &[&[0, 0]]);
        let mut img = RgbImage::from_pixel(40, 10, GREY);
        draw_hypothesis_ids(&mut img, &s.view(), 0, &whole(&s.view())).unwrap();
        // The number's 10 x 14 box is centred on (3, 4), the owned pixel nearest to the mean:
        // its right margin is column 7; nothing is drawn at the mean or on the far block.
        let black = Rgb([0, 0, 0]);
        assert_eq!(*img.get_pixel(7, 4), black);
        assert_eq!(*img.get_pixel(3, 4), black);
        assert_eq!(*img.get_pixel(3, 0), Rgb([255, 255, 255]));
        assert_eq!(*img.get_pixel(8, 4), GREY);
        assert_eq!(*img.get_pixel(19, 4), GREY);
        assert_eq!(*img.get_pixel(37, 4), GREY);
    }

    #[test]
    fn png_is_written_and_decodes_back() {
        let dir = tempfile::tempdir().unwrap();
        let a = RgbImage::from_pixel(7, 5, Rgb([1, 2, 3]));
        let b = RgbImage::from_pixel(4, 9, Rgb([250, 0, 9]));
        let both = hstack(&a, &b);
        assert_eq!(both.dimensions(), (11, 9));
        assert_eq!(*both.get_pixel(6, 4), Rgb([1, 2, 3]));
        assert_eq!(*both.get_pixel(6, 6), NO_RETURN);
        assert_eq!(*both.get_pixel(7, 8), Rgb([250, 0, 9]));
        let tall = vstack(&a, &b);
        assert_eq!(tall.dimensions(), (7, 14));
        assert_eq!(*tall.get_pixel(6, 4), Rgb([1, 2, 3]));
        assert_eq!(*tall.get_pixel(3, 5), Rgb([250, 0, 9]));
        assert_eq!(*tall.get_pixel(5, 5), NO_RETURN);
        let path = dir.path().join("both.png");
        save_png(&both, &path).unwrap();
        let back = image::open(&path).unwrap().to_rgb8();
        assert_eq!(back, both);
        let bad = dir.path().join("no/such/dir/x.png");
        let e = save_png(&both, &bad).unwrap_err().to_string();
        assert!(e.starts_with(&bad.display().to_string()), "{e}");
    }
}
