//! The part of the camera image a person needs: the workspace's projection with a margin,
//! enlarged by a whole factor (nearest neighbour, so patch borders stay sharp).

use image::RgbImage;
use jumble_types::{Aabb, Intrinsics, Pose};

/// A crop of a `native_width` x `native_height` image, enlarged `scale` times.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Zoom {
    pub native_width: u32,
    pub native_height: u32,
    /// The crop: top-left pixel and size, inside the native image.
    pub x0: u32,
    pub y0: u32,
    pub width: u32,
    pub height: u32,
    pub scale: u32,
}

/// The largest enlargement: beyond it the camera's pixels are bigger than the ids drawn on them.
pub const MAX_SCALE: u32 = 4;

impl Zoom {
    /// The whole image, not enlarged.
    pub fn identity(width: u32, height: u32) -> Zoom {
        Zoom {
            native_width: width,
            native_height: height,
            x0: 0,
            y0: 0,
            width,
            height,
            scale: 1,
        }
    }

    /// The bounding box of the workspace's eight corners in the image, grown by `margin`
    /// pixels and clipped to the image, enlarged so that it fills about the native image's
    /// size (by 1 to [`MAX_SCALE`]). The whole image when a corner is behind the camera or the
    /// calibration is not finite.
    pub fn workspace(
        width: u32,
        height: u32,
        intrinsics: &Intrinsics,
        world_from_camera: &Pose,
        workspace: &Aabb,
        margin: u32,
    ) -> Zoom {
        let full = Zoom::identity(width, height);
        let camera_from_world = world_from_camera.inverse();
        let (lo, hi) = (workspace.min, workspace.max);
        let mut bounds = (
            f32::INFINITY,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NEG_INFINITY,
        );
        for corner in 0..8 {
            let pick = |axis: usize| {
                if corner >> axis & 1 == 0 {
                    lo[axis]
                } else {
                    hi[axis]
                }
            };
            let p = camera_from_world.transform_point([pick(0), pick(1), pick(2)]);
            match intrinsics.project(p) {
                Some((u, v)) if u.is_finite() && v.is_finite() => {
                    bounds = (
                        bounds.0.min(u),
                        bounds.1.min(v),
                        bounds.2.max(u),
                        bounds.3.max(v),
                    );
                }
                _ => return full,
            }
        }
        let m = margin as f32;
        let clip = |v: f32, n: u32| v.clamp(0.0, n as f32) as u32;
        let x0 = clip((bounds.0 - m).floor(), width);
        let y0 = clip((bounds.1 - m).floor(), height);
        let x1 = clip((bounds.2 + m).ceil() + 1.0, width);
        let y1 = clip((bounds.3 + m).ceil() + 1.0, height);
        Zoom::fit(width, height, (x0, y0, x1, y1)).unwrap_or(full)
    }

    /// The bounding box of `pixels` (row-major indices into the image; others are ignored),
    /// grown by `margin` pixels and clipped to the image, enlarged as [`Zoom::workspace`] does;
    /// None without a pixel in the image.
    pub fn around(
        width: u32,
        height: u32,
        pixels: impl IntoIterator<Item = u32>,
        margin: u32,
    ) -> Option<Zoom> {
        let n = u64::from(width) * u64::from(height);
        let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
        for p in pixels {
            if u64::from(p) >= n {
                continue;
            }
            let (x, y) = (p % width, p / width);
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
        }
        let grown = (
            x0.saturating_sub(margin),
            y0.saturating_sub(margin),
            x1.saturating_add(margin).min(width),
            y1.saturating_add(margin).min(height),
        );
        Zoom::fit(width, height, grown)
    }

    /// The crop `(x0, y0, x1, y1)` (half-open, inside the image), enlarged by the largest
    /// whole factor (1 to [`MAX_SCALE`]) that keeps it within the native image's size; None
    /// for an empty crop.
    fn fit(width: u32, height: u32, (x0, y0, x1, y1): (u32, u32, u32, u32)) -> Option<Zoom> {
        if x1 <= x0 || y1 <= y0 || x1 > width || y1 > height {
            return None;
        }
        let (w, h) = (x1 - x0, y1 - y0);
        Some(Zoom {
            native_width: width,
            native_height: height,
            x0,
            y0,
            width: w,
            height: h,
            scale: (width / w).min(height / h).clamp(1, MAX_SCALE),
        })
    }

    /// Size of the zoomed picture.
    pub fn size(&self) -> (u32, u32) {
        (self.width * self.scale, self.height * self.scale)
    }

    /// The native pixel under zoomed pixel (`x`, `y`).
    fn native(&self, x: u32, y: u32) -> (u32, u32) {
        (self.x0 + x / self.scale, self.y0 + y / self.scale)
    }

    /// The crop of `img` (a native image), enlarged; pixels outside `img` are
    /// [`NO_RETURN`](crate::NO_RETURN).
    pub fn image(&self, img: &RgbImage) -> RgbImage {
        let (w, h) = self.size();
        RgbImage::from_fn(w, h, |x, y| {
            let (u, v) = self.native(x, y);
            img.get_pixel_checked(u, v)
                .copied()
                .unwrap_or(crate::NO_RETURN)
        })
    }

    /// A per-pixel map of the native image, cropped and enlarged the same way (`fill` where the
    /// map is short).
    pub(crate) fn map<T: Copy>(&self, native: &[T], fill: T) -> Vec<T> {
        let (w, h) = self.size();
        let mut out = Vec::with_capacity(w as usize * h as usize);
        for y in 0..h {
            for x in 0..w {
                let (u, v) = self.native(x, y);
                let i = v as usize * self.native_width as usize + u as usize;
                out.push(native.get(i).copied().unwrap_or(fill));
            }
        }
        out
    }

    /// The intrinsics of the zoomed picture: a point projects onto the zoomed pixel that shows
    /// the native pixel it projects onto (pixel centres at whole coordinates).
    pub fn intrinsics(&self, k: &Intrinsics) -> Intrinsics {
        let s = self.scale as f32;
        Intrinsics {
            fx: k.fx * s,
            fy: k.fy * s,
            cx: (k.cx + 0.5 - self.x0 as f32) * s - 0.5,
            cy: (k.cy + 0.5 - self.y0 as f32) * s - 0.5,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    /// A camera 1 m above the table looking straight down (camera z = -world z).
    fn top_down() -> Pose {
        Pose::from_rotation_translation(
            [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
            [0.0, 0.0, 1.0],
        )
    }

    #[test]
    fn the_workspace_is_cropped_with_its_margin_and_enlarged() {
        let k = Intrinsics::KINECT_V1;
        // 0.2 m x 0.2 m at 1 m (and 0.9 m at its top): about 116 px square around the centre.
        let ws = Aabb::new([-0.1, -0.1, 0.0], [0.1, 0.1, 0.1]);
        let z = Zoom::workspace(640, 480, &k, &top_down(), &ws, 10);
        let half = 0.1 / 0.9 * k.fx;
        assert_eq!(z.x0, (319.5 - half - 10.0).floor() as u32);
        assert_eq!(z.y0, (239.5 - half - 10.0).floor() as u32);
        assert!((z.width as f32 - (2.0 * half + 22.0)).abs() <= 2.0, "{z:?}");
        assert_eq!(z.scale, 480 / z.height);
        assert_eq!(z.size(), (z.width * z.scale, z.height * z.scale));
        // A point lands where its native pixel is shown.
        let kz = z.intrinsics(&k);
        let p = [0.05, 0.02, 1.0];
        let (u, v) = k.project(p).unwrap();
        let (uz, vz) = kz.project(p).unwrap();
        let shown = z.native(uz.round() as u32, vz.round() as u32);
        assert_eq!(shown, (u.round() as u32, v.round() as u32));
    }

    #[test]
    fn a_workspace_behind_the_camera_or_off_the_image_shows_the_whole_image() {
        let k = Intrinsics::KINECT_V1;
        let behind = Aabb::new([-0.1, -0.1, 1.5], [0.1, 0.1, 2.0]);
        let z = Zoom::workspace(640, 480, &k, &top_down(), &behind, 10);
        assert_eq!(z, Zoom::identity(640, 480));
        let aside = Aabb::new([5.0, 5.0, 0.0], [6.0, 6.0, 0.1]);
        let z = Zoom::workspace(640, 480, &k, &top_down(), &aside, 10);
        assert_eq!(z, Zoom::identity(640, 480));
    }

    #[test]
    fn a_crop_around_pixels_holds_them_all_with_the_margin() {
        // Pixels (10, 20) and (49, 59) of a 640 x 480 image, and one index beyond the image.
        let z = Zoom::around(640, 480, [20 * 640 + 10, 59 * 640 + 49, 640 * 480], 5).unwrap();
        assert_eq!((z.x0, z.y0, z.width, z.height), (5, 15, 50, 50));
        assert_eq!(z.scale, MAX_SCALE);
        // At the image border the margin is clipped.
        let z = Zoom::around(640, 480, [0, 640 * 480 - 1], 5).unwrap();
        assert_eq!(z, Zoom::identity(640, 480));
        assert_eq!(Zoom::around(640, 480, [], 5), None);
        assert_eq!(Zoom::around(640, 480, [u32::MAX], 5), None);
    }

    #[test]
    fn zoomed_pixels_repeat_their_native_pixel() {
        let img = RgbImage::from_fn(4, 3, |x, y| Rgb([x as u8, y as u8, 0]));
        let z = Zoom {
            x0: 1,
            y0: 1,
            width: 2,
            height: 2,
            scale: 3,
            ..Zoom::identity(4, 3)
        };
        let out = z.image(&img);
        assert_eq!(out.dimensions(), (6, 6));
        assert_eq!(*out.get_pixel(0, 0), Rgb([1, 1, 0]));
        assert_eq!(*out.get_pixel(5, 2), Rgb([2, 1, 0]));
        assert_eq!(*out.get_pixel(5, 5), Rgb([2, 2, 0]));
        let map: Vec<u32> = (0..12).collect();
        let zoomed = z.map(&map, u32::MAX);
        assert_eq!(zoomed[0], 5);
        assert_eq!(zoomed[5 * 6 + 5], 10);
        // A short map is filled, never indexed out of range.
        assert_eq!(z.map(&map[..3], 99)[0], 99);
    }
}
