//! A synthetic belief drawn the way the paper's figures look, as a 2 x 2 grid: the camera image
//! and its patches (Fig. 11) on top; the most likely composition with a grasp (Fig. 7, 13)
//! and a competing composition below.
//!
//! `cargo run -p jumble-viz --example fig -- [OUT.png]` (default `fig.png`).

use jumble_types::messages::Grasp;
use jumble_types::{Intrinsics, PointXYZRGB, Pose};
use jumble_viz::synthetic::{Rect, RectBelief};
use jumble_viz::{
    Zoom, camera_image, draw_belief, draw_grasp, draw_hypothesis_ids, draw_patch_ids, draw_patches,
    hstack, save_png, vstack,
};

const W: u32 = 640;
const H: u32 = 480;
/// The camera looks straight down from 1 m above the table.
const CAMERA_HEIGHT: f32 = 1.0;

/// Patches as pixel rectangles with their colour.
const PATCHES: [(Rect, [u8; 3]); 6] = [
    ((100, 150, 220, 230), [205, 40, 35]), // 0: red box, top
    ((100, 230, 220, 300), [150, 25, 25]), // 1: red box, front face
    ((300, 120, 360, 260), [60, 170, 70]), // 2: green can, lit side
    ((360, 120, 400, 260), [35, 115, 45]), // 3: green can, shadow side
    ((450, 280, 560, 380), [40, 80, 200]), // 4: blue box
    ((250, 330, 330, 400), [45, 95, 190]), // 5: a blue box of the same colour nearby
];

/// Compositions: per particle, the hypothesis of each patch, and its weight.
const PARTICLES: [([u16; 6], f32); 3] = [
    ([0, 0, 1, 1, 2, 3], 0.6),
    ([0, 0, 1, 2, 3, 3], 0.3),
    ([0, 1, 2, 2, 3, 4], 0.1),
];

/// A small deterministic texture so flat colours look like a photograph.
fn jitter(u: u32, v: u32) -> i32 {
    let h = (u.wrapping_mul(73_856_093) ^ v.wrapping_mul(19_349_663)).wrapping_mul(2_654_435_761);
    (h >> 27) as i32 - 16
}

fn shade(c: [u8; 3], d: i32) -> [u8; 3] {
    c.map(|x| (x as i32 + d / 2).clamp(0, 255) as u8)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "fig.png".to_string());
    let k = Intrinsics::KINECT_V1;

    // The cloud: table everywhere, no return beyond its far edge, objects 5 cm tall.
    let mut points = Vec::with_capacity((W * H) as usize);
    for v in 0..H {
        for u in 0..W {
            let object = PATCHES
                .iter()
                .find(|((u0, v0, u1, v1), _)| (*u0..*u1).contains(&u) && (*v0..*v1).contains(&v));
            let (depth, colour) = match object {
                Some((_, c)) => (CAMERA_HEIGHT - 0.05, shade(*c, jitter(u, v))),
                None if v < 40 => {
                    points.push(PointXYZRGB::INVALID);
                    continue;
                }
                None => (CAMERA_HEIGHT, shade([150, 135, 115], jitter(u, v))),
            };
            points.push(PointXYZRGB {
                x: (u as f32 - k.cx) * depth / k.fx,
                y: (v as f32 - k.cy) * depth / k.fy,
                z: depth,
                rgba: [colour[0], colour[1], colour[2], 255],
            });
        }
    }

    // The belief: a patch per rectangle, the particles' weights as listed.
    let rects = PATCHES.map(|(rect, _)| rect);
    let compositions = PARTICLES.map(|(labels, _)| labels);
    let compositions: Vec<&[u16]> = compositions.iter().map(|l| &l[..]).collect();
    let mut belief = RectBelief::new(W, H, &rects, &compositions);
    for (particle, (_, weight)) in belief.particles.iter_mut().zip(PARTICLES) {
        particle.weight = weight;
    }
    let view = belief.view();

    let camera = camera_image(W, H, &points)?;
    let whole = Zoom::identity(W, H);

    let mut patch_panel = camera.clone();
    draw_patches(&mut patch_panel, &view, &whole)?;
    draw_patch_ids(&mut patch_panel, &view, &whole)?;

    // Camera x = world x, camera y = -world y, camera z = -world z, 1 m above the table.
    let world_from_camera = Pose::from_rotation_translation(
        [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
        [0.0, 0.0, CAMERA_HEIGHT],
    );
    // Grasp the green can (hypothesis 1 of the best composition) across its width.
    let (cu, cv) = (350.0, 230.0);
    let z = 0.03;
    let depth = CAMERA_HEIGHT - z;
    let grasp = Grasp {
        centre: [(cu - k.cx) * depth / k.fx, -(cv - k.cy) * depth / k.fy, z],
        yaw: 0.0,
        width: 0.1,
        grasp_z: z,
    };
    let mut best_panel = camera.clone();
    draw_belief(&mut best_panel, &view, 0, &whole)?;
    draw_hypothesis_ids(&mut best_panel, &view, 0, &whole)?;
    draw_grasp(&mut best_panel, &grasp, &k, &world_from_camera)
        .ok_or("the grasp does not project into the camera")?;

    let mut other_panel = camera.clone();
    draw_belief(&mut other_panel, &view, 1, &whole)?;
    draw_hypothesis_ids(&mut other_panel, &view, 1, &whole)?;

    let top = hstack(&camera, &patch_panel);
    let bottom = hstack(&best_panel, &other_panel);
    let figure = vstack(&top, &bottom);
    save_png(&figure, &out)?;
    println!("wrote {out} ({} x {})", figure.width(), figure.height());
    Ok(())
}
