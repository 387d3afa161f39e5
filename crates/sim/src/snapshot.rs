//! A picture of the world. [`render_png`]: MuJoCo's own renderer, offscreen on EGL (a GPU's,
//! or Mesa's software device on a headless machine), two views side by side. [`write_png`],
//! where no EGL is to be had: the geoms projected onto two planes (front: looking at the palm
//! from +x; side: looking along +y), drawn far to near. Either is enough to see the grasp, the
//! bottle's slide and whether the lid is open (the lid turns green once its detent has given
//! way).

use std::path::Path;

use mujoco_rs::prelude::*;
use nalgebra::Vector3;
use plotters::prelude::*;

use crate::mjcf::PALM_HEIGHT_M;
use crate::skin::rotation;
use crate::world::World;

/// Pixels per view (each view is square).
const VIEW_PX: u32 = 600;
/// Metres shown across a view.
const VIEW_M: f64 = 0.30;
/// Centre of each view in the palm frame: (horizontal, z) of the front and the side view.
const CENTRES_M: [[f64; 2]; 2] = [[0.03, 0.0], [0.06, 0.0]];

/// The picture could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write the snapshot {path}: {reason}")]
pub struct SnapshotError {
    /// The file.
    pub path: String,
    /// What went wrong.
    pub reason: String,
}

struct Shape {
    points: Vec<[f64; 3]>,
    /// Round shapes (spheres, capsule ends) are drawn as circles of this radius at each point.
    radius: Option<f64>,
    color: RGBColor,
}

fn shapes(world: &World) -> Vec<Shape> {
    let model = world.model();
    let data = world.data();
    let opened = world.bottle().is_some_and(|b| b.opened);
    let lid_ids: Vec<usize> =
        ["lid", "lid_lip"].into_iter().filter_map(|n| model.name_to_id(MjtObjBase::mjOBJ_GEOM, n)).collect();
    let mut out = Vec::new();
    for g in 0..model.geom_type().len() {
        let pos = data.geom_xpos()[g];
        let pos = [pos[0], pos[1], pos[2] - PALM_HEIGHT_M];
        let mat = data.geom_xmat()[g];
        let size = model.geom_size()[g];
        let rgba = model.geom_rgba()[g];
        let mut color = RGBColor((rgba[0] * 255.0) as u8, (rgba[1] * 255.0) as u8, (rgba[2] * 255.0) as u8);
        if opened && lid_ids.contains(&g) {
            color = RGBColor(40, 200, 80);
        }
        let rot = rotation(&mat);
        let at = |v: [f64; 3]| (rot * Vector3::from(v) + Vector3::from(pos)).into();
        let (points, radius) = match model.geom_type()[g] {
            MjtGeomBase::mjGEOM_SPHERE => (vec![pos], Some(size[0])),
            MjtGeomBase::mjGEOM_CAPSULE => {
                let n = 8;
                let pts = (0..=n)
                    .map(|i| at([0.0, 0.0, size[1] * (2.0 * f64::from(i) / f64::from(n) - 1.0)]))
                    .collect();
                (pts, Some(size[0]))
            }
            MjtGeomBase::mjGEOM_BOX => {
                let mut pts = Vec::new();
                for sx in [-1.0, 1.0] {
                    for sy in [-1.0, 1.0] {
                        for sz in [-1.0, 1.0] {
                            pts.push(at([sx * size[0], sy * size[1], sz * size[2]]));
                        }
                    }
                }
                (pts, None)
            }
            MjtGeomBase::mjGEOM_CYLINDER => {
                let mut pts = Vec::new();
                for k in 0..24 {
                    let a = std::f64::consts::TAU * f64::from(k) / 24.0;
                    for sz in [-1.0, 1.0] {
                        pts.push(at([size[0] * a.cos(), size[0] * a.sin(), sz * size[1]]));
                    }
                }
                (pts, None)
            }
            MjtGeomBase::mjGEOM_MESH => {
                // A convex body's outline is the hull of its vertices (the bottle's, the lid's).
                let Ok(mesh) = usize::try_from(model.geom_dataid()[g]) else { continue };
                let (from, n) = (model.mesh_vertadr()[mesh], model.mesh_vertnum()[mesh]);
                let (Ok(from), Ok(n)) = (usize::try_from(from), usize::try_from(n)) else { continue };
                let pts = model.mesh_vert()[from..from + n]
                    .iter()
                    .map(|v| at([f64::from(v[0]), f64::from(v[1]), f64::from(v[2])]))
                    .collect();
                (pts, None)
            }
            _ => continue,
        };
        out.push(Shape { points, radius, color });
    }
    out
}

fn hull(mut pts: Vec<(i32, i32)>) -> Vec<(i32, i32)> {
    pts.sort_unstable();
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: (i32, i32), a: (i32, i32), b: (i32, i32)| {
        i64::from(a.0 - o.0) * i64::from(b.1 - o.1) - i64::from(a.1 - o.1) * i64::from(b.0 - o.0)
    };
    let mut lower: Vec<(i32, i32)> = Vec::new();
    for &p in &pts {
        while lower.len() >= 2 && cross(lower[lower.len() - 2], lower[lower.len() - 1], p) <= 0 {
            lower.pop();
        }
        lower.push(p);
    }
    let mut upper: Vec<(i32, i32)> = Vec::new();
    for &p in pts.iter().rev() {
        while upper.len() >= 2 && cross(upper[upper.len() - 2], upper[upper.len() - 1], p) <= 0 {
            upper.pop();
        }
        upper.push(p);
    }
    lower.pop();
    upper.pop();
    lower.extend(upper);
    lower
}

/// Writes a PNG of the world: front view on the left, side view on the right, `title` above
/// them, each view named and a scale bar.
pub fn write_png(world: &World, path: &Path, title: &str) -> Result<(), SnapshotError> {
    let err = |reason: String| SnapshotError { path: path.display().to_string(), reason };
    blindswitch_figures::init().map_err(|e| err(e.to_string()))?;
    let root = BitMapBackend::new(path, (2 * VIEW_PX, VIEW_PX)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let scale = f64::from(VIEW_PX) / VIEW_M;
    let all = shapes(world);
    // Front: horizontal y, the viewer at +x (far = small x). Side: horizontal x, the viewer
    // at -y (far = large y).
    for (view, (h_axis, depth_axis, far_first_sign)) in
        [(1usize, 0usize, 1.0), (0, 1, -1.0)].into_iter().enumerate()
    {
        let x0 = view as i32 * VIEW_PX as i32;
        let centre = CENTRES_M[view];
        let project = |p: [f64; 3]| {
            let u = (p[h_axis] - centre[0] + VIEW_M / 2.0) * scale;
            let v = (VIEW_M / 2.0 - (p[2] - centre[1])) * scale;
            (x0 + u as i32, v as i32)
        };
        let mut order: Vec<&Shape> = all.iter().collect();
        let depth = |s: &Shape| s.points.iter().map(|p| p[depth_axis]).sum::<f64>() / s.points.len() as f64;
        order.sort_by(|a, b| (far_first_sign * depth(a)).total_cmp(&(far_first_sign * depth(b))));
        for shape in order {
            let style = ShapeStyle::from(&shape.color).filled();
            match shape.radius {
                Some(r) => {
                    let px = ((r * scale) as i32).max(1);
                    for p in &shape.points {
                        root.draw(&Circle::new(project(*p), px, style)).map_err(|e| err(e.to_string()))?;
                    }
                }
                None => {
                    let pts = hull(shape.points.iter().map(|p| project(*p)).collect());
                    root.draw(&Polygon::new(pts, style)).map_err(|e| err(e.to_string()))?;
                }
            }
        }
    }
    root.draw(&PathElement::new(vec![(VIEW_PX as i32, 0), (VIEW_PX as i32, VIEW_PX as i32)], BLACK))
        .map_err(|e| err(e.to_string()))?;
    let text = |t: &str, at: (i32, i32), style: TextStyle| root.draw(&Text::new(t.to_owned(), at, style));
    text(title, (12, 10), blindswitch_figures::title()).map_err(|e| err(e.to_string()))?;
    for (view, name) in
        ["front: the palm seen from +x (y to the right)", "side: seen along +y (x to the right)"]
            .into_iter()
            .enumerate()
    {
        let x0 = view as i32 * VIEW_PX as i32;
        text(name, (x0 + 12, 40), blindswitch_figures::label()).map_err(|e| err(e.to_string()))?;
        // A 50 mm scale bar in the bottom left corner of each view.
        let bar = (0.05 * scale) as i32;
        let y = VIEW_PX as i32 - 24;
        root.draw(&PathElement::new(vec![(x0 + 12, y), (x0 + 12 + bar, y)], BLACK.stroke_width(3)))
            .map_err(|e| err(e.to_string()))?;
        text("50 mm", (x0 + 20 + bar, y - 8), blindswitch_figures::small())
            .map_err(|e| err(e.to_string()))?;
    }
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

/// Pixels of each rendered view.
const RENDER_W: u32 = 640;
/// See [`RENDER_W`].
const RENDER_H: u32 = 560;
/// The band above the views that holds the title and the view names.
const BAND_PX: u32 = 64;

/// Writes a PNG of the world through MuJoCo's renderer: a view from the front (the palm seen
/// from +x) and one from the side (along +y), `title` and the view names above them. Fails
/// with the reason where no OpenGL context can be made (no EGL), so the caller can fall back
/// to [`write_png`].
pub fn render_png(world: &World, path: &Path, title: &str) -> Result<(), SnapshotError> {
    use mujoco_rs::renderer::MjRenderer;
    let err = |reason: String| SnapshotError { path: path.display().to_string(), reason };
    blindswitch_figures::init().map_err(|e| err(e.to_string()))?;
    let mut renderer = MjRenderer::builder()
        .width(RENDER_W)
        .height(RENDER_H)
        .build(world.model())
        .map_err(|e| err(format!("MuJoCo's renderer has no OpenGL context (EGL): {e}")))?;
    // The scene update takes the data mutably (MuJoCo's C signature); the world's stays as it is.
    let mut data = world.data().clone();
    let (w, h) = (RENDER_W as usize, RENDER_H as usize);
    let width = 2 * w;
    let mut canvas = vec![255u8; width * (h + BAND_PX as usize) * 3];
    // Azimuth and elevation in degrees; the free camera looks at the model's centre.
    for (view, (azimuth, elevation)) in [(180.0, -20.0), (90.0, -10.0)].into_iter().enumerate() {
        let mut camera = MjvCamera::new_free(world.model());
        camera.azimuth = azimuth;
        camera.elevation = elevation;
        camera.distance *= 0.9;
        renderer.set_camera(camera);
        renderer.sync_data(&mut data).map_err(|e| err(e.to_string()))?;
        renderer.render().map_err(|e| err(e.to_string()))?;
        let rgb = renderer.rgb_flat().ok_or_else(|| err("the renderer gave no RGB image".into()))?;
        for y in 0..h {
            let at = ((y + BAND_PX as usize) * width + view * w) * 3;
            canvas[at..at + 3 * w].copy_from_slice(&rgb[y * w * 3..(y + 1) * w * 3]);
        }
    }
    {
        let root =
            BitMapBackend::with_buffer(&mut canvas, (width as u32, h as u32 + BAND_PX)).into_drawing_area();
        let text = |t: &str, at: (i32, i32), style: TextStyle| root.draw(&Text::new(t.to_owned(), at, style));
        text(title, (12, 8), blindswitch_figures::title()).map_err(|e| err(e.to_string()))?;
        for (view, name) in
            ["front: azimuth 180 deg, elevation -20 deg", "side: azimuth 90 deg, elevation -10 deg"]
                .into_iter()
                .enumerate()
        {
            text(name, (view as i32 * RENDER_W as i32 + 12, 38), blindswitch_figures::label())
                .map_err(|e| err(e.to_string()))?;
        }
        root.present().map_err(|e| err(e.to_string()))?;
    }
    let file = std::fs::File::create(path).map_err(|e| err(e.to_string()))?;
    let mut encoder = mujoco_rs::renderer::png::Encoder::new(
        std::io::BufWriter::new(file),
        width as u32,
        h as u32 + BAND_PX,
    );
    encoder.set_color(mujoco_rs::renderer::png::ColorType::Rgb);
    encoder.set_depth(mujoco_rs::renderer::png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(|e| err(e.to_string()))?;
    writer.write_image_data(&canvas).map_err(|e| err(e.to_string()))?;
    writer.finish().map_err(|e| err(e.to_string()))?;
    Ok(())
}
