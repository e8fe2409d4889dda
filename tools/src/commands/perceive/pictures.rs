//! The pictures of one perceived frame: `camera.png`, the camera image as the sensor gave it
//! (full size, black where there is no return), and, cropped to the workspace and enlarged as
//! the step pictures of `jumble run` are (around the pile), `patches.png`, `connections.png`,
//! `compositions.png`.

use super::compositions::Composition;
use crate::commands::run::pictures::{CAPTION_SCALE, row, titled, zoom_of};
use jumble_types::belief::BeliefView;
use jumble_types::messages::CameraHeader;
use jumble_viz::{Rgb, RgbImage, Zoom};
use std::path::Path;

/// How much the camera image is darkened under the connections, so that the lines stand out.
const DIM: f32 = 0.45;

/// Caption lines per composition in `compositions.png`: a real frame's may have 100 objects.
const CAPTION_LINES: usize = 3;

/// Where the plain camera image has no return.
const NO_RETURN: Rgb<u8> = Rgb([0, 0, 0]);

/// A frame's pictures: the plain camera image, its crop that every panel shows, and the zoom.
pub struct Pictures<'a> {
    pub view: &'a BeliefView<'a>,
    pub plain: RgbImage,
    pub camera: RgbImage,
    pub zoom: Zoom,
}

impl<'a> Pictures<'a> {
    pub fn new(
        header: &'a CameraHeader,
        view: &'a BeliefView<'a>,
        points: &[jumble_types::PointXYZRGB],
    ) -> anyhow::Result<Pictures<'a>> {
        let zoom = zoom_of(header, Some(view));
        let (w, h) = (header.width, header.height);
        let plain = jumble_viz::camera_image_on(w, h, points, NO_RETURN)?;
        let camera = zoom.image(&jumble_viz::camera_image(w, h, points)?);
        Ok(Pictures {
            view,
            plain,
            camera,
            zoom,
        })
    }

    /// All four pictures into `dir`.
    pub fn write(&self, dir: &Path, top: &[Composition]) -> anyhow::Result<()> {
        jumble_viz::save_png(&self.plain, dir.join("camera.png"))?;
        jumble_viz::save_png(&self.patches()?, dir.join("patches.png"))?;
        jumble_viz::save_png(&self.connections()?, dir.join("connections.png"))?;
        jumble_viz::save_png(&self.compositions(top)?, dir.join("compositions.png"))?;
        Ok(())
    }

    /// The camera image beside every patch filled and numbered, the most likely composition
    /// outlined in white.
    fn patches(&self) -> anyhow::Result<RgbImage> {
        let mut panel = self.camera.clone();
        jumble_viz::draw_patches(&mut panel, self.view, &self.zoom)?;
        jumble_viz::draw_patch_ids(&mut panel, self.view, &self.zoom)?;
        let img = row(&[
            titled(self.camera.clone(), "CAMERA"),
            titled(panel, "PATCHES"),
        ]);
        let caption = [format!(
            "{} PATCHES OF {} POINTS; WHITE: THE MOST LIKELY COMPOSITION",
            self.view.patches.len(),
            self.view.points.len()
        )];
        Ok(jumble_viz::with_caption(&img, &caption, CAPTION_SCALE))
    }

    /// The possible direct connections between patches, coloured by P(same object).
    fn connections(&self) -> anyhow::Result<RgbImage> {
        let mut panel = self.camera.clone();
        for p in panel.pixels_mut() {
            *p = Rgb(p.0.map(|c| (f32::from(c) * DIM) as u8));
        }
        jumble_viz::draw_patches(&mut panel, self.view, &self.zoom)?;
        jumble_viz::draw_connections(&mut panel, self.view, &self.zoom)?;
        jumble_viz::draw_patch_ids(&mut panel, self.view, &self.zoom)?;
        let legend = jumble_viz::probability_legend(panel.width(), CAPTION_SCALE);
        let img = jumble_viz::vstack(&titled(panel, "POSSIBLE CONNECTIONS"), &legend);
        let caption = [format!(
            "{} POSSIBLE CONNECTIONS, COLOURED BY P(SAME OBJECT)",
            self.view.edges.len()
        )];
        Ok(jumble_viz::with_caption(&img, &caption, CAPTION_SCALE))
    }

    /// The camera image and the (up to) five most likely compositions, three to a row, each
    /// with its probability; the caption lists their objects by patch id, wrapped to the
    /// picture's width (at most [`CAPTION_LINES`] lines each; `perceive.json` has them all).
    fn compositions(&self, top: &[Composition]) -> anyhow::Result<RgbImage> {
        let n = self.view.patches.len();
        let mut panels = vec![titled(self.camera.clone(), "CAMERA")];
        let mut captions = Vec::new();
        for (k, c) in top.iter().enumerate() {
            let mut panel = self.camera.clone();
            jumble_viz::draw_composition(&mut panel, self.view, &c.labels(n), &self.zoom)?;
            jumble_viz::draw_patch_ids(&mut panel, self.view, &self.zoom)?;
            let title = format!(
                "{}) P {:.3}, {} OBJECTS",
                k + 1,
                c.probability,
                c.hypotheses.len()
            );
            panels.push(titled(panel, &title));
            let mut items = vec![format!("{}) P {:.3}:", k + 1, c.probability)];
            items.extend(c.hypotheses.iter().map(|o| {
                let ids: Vec<String> = o.iter().map(u16::to_string).collect();
                format!("[{}]", ids.join(" "))
            }));
            captions.push(items);
        }
        let rows: Vec<RgbImage> = panels.chunks(3).map(row).collect();
        let mut img = rows[0].clone();
        for r in &rows[1..] {
            img = jumble_viz::vstack(&img, r);
        }
        let mut caption: Vec<String> = captions
            .iter()
            .flat_map(|items| {
                jumble_viz::wrap_items(items, img.width(), CAPTION_SCALE, CAPTION_LINES)
            })
            .collect();
        if top.is_empty() {
            caption.push("NO COMPOSITION: THE FRAME HAS NO PATCH".to_string());
        }
        Ok(jumble_viz::with_caption(&img, &caption, CAPTION_SCALE))
    }
}
