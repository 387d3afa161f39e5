//! The 368 taxels as a picture laid out on the hand: each patch a grid of cells where it sits
//! (fingers left to right index, middle, ring, thumb; fingertip at the top, then the phalanges
//! toward the palm; the three palm patches below). The dashboard draws it in the browser and
//! the Foxglove bridge sends it as an image; both take the layout from here.

use blindswitch_schemas::layout::{PatchSite, SKIN, TAXELS};

/// Cells of a finger's column, and of the gap to the next.
const COLUMN: usize = 7;
/// Picture size in cells.
pub const WIDTH_CELLS: usize = 4 * COLUMN;
/// See [`WIDTH_CELLS`].
pub const HEIGHT_CELLS: usize = 26;
/// Counts above baseline drawn at full colour (about 2.5 N on uSkin's z axis).
pub const FULL_SCALE_COUNTS: f64 = 3000.0;

/// Each taxel's normal (z) counts above its baseline, the lowest z it has shown: pressing
/// only raises z, and the XELA counts carry a per-taxel offset of thousands that would drown
/// the touch in the picture.
#[derive(Debug, Clone, Default)]
pub struct AboveBaseline {
    baseline_z: Vec<f64>,
    above: Vec<f64>,
}

impl AboveBaseline {
    /// Takes a frame's raw counts (x, y, z per taxel) and returns z above baseline per taxel.
    /// A frame of the wrong length is ignored (the last picture stays).
    pub fn update(&mut self, raw: &[u16]) -> &[f64] {
        if raw.len() == 3 * TAXELS {
            if self.baseline_z.len() != TAXELS {
                self.baseline_z = vec![f64::INFINITY; TAXELS];
                self.above = vec![0.0; TAXELS];
            }
            for i in 0..TAXELS {
                let z = f64::from(raw[3 * i + 2]);
                self.baseline_z[i] = self.baseline_z[i].min(z);
                self.above[i] = z - self.baseline_z[i];
            }
        }
        &self.above
    }

    /// The newest values (empty before the first frame).
    pub fn values(&self) -> &[f64] {
        &self.above
    }
}

/// Where one patch's taxels lie in the picture: the cell of its first taxel, and its grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PatchCells {
    /// Patch name (`index_tip`, `palm2`, ...).
    pub name: &'static str,
    /// Column and row of the patch's top-left cell.
    pub x: usize,
    /// See `x`.
    pub y: usize,
    /// Grid width and height in taxels: taxel `k` of the patch sits at (k % cols, k / cols).
    pub cols: usize,
    /// See `cols`.
    pub rows: usize,
    /// Index of the patch's first taxel in the frame.
    pub first_taxel: usize,
}

/// Every patch's cells.
pub fn layout() -> Vec<PatchCells> {
    SKIN.iter()
        .map(|p| {
            let (x, y, cols, rows) = match p.site {
                PatchSite::Fingertip { finger } => (finger * COLUMN, 0, 5, 6),
                PatchSite::Phalanx { finger, segment } => {
                    (finger * COLUMN, 7 + (2 - segment.min(2)) * 5, 4, 4)
                }
                PatchSite::Palm { patch } => (patch * 8, 22, 6, 4),
            };
            debug_assert_eq!(cols * rows, p.taxels, "{}", p.name);
            PatchCells { name: p.name, x, y, cols, rows, first_taxel: p.first_taxel }
        })
        .collect()
}

/// The layout and the taxel values (counts above baseline, `TAXELS` of them or none yet) as
/// the dashboard's JSON.
pub fn layout_json(taxels: &[f64]) -> serde_json::Value {
    serde_json::json!({
        "width": WIDTH_CELLS,
        "height": HEIGHT_CELLS,
        "full_scale": FULL_SCALE_COUNTS,
        "patches": layout().iter().map(|p| serde_json::json!({
            "name": p.name, "x": p.x, "y": p.y, "cols": p.cols, "rows": p.rows, "first": p.first_taxel,
        })).collect::<Vec<_>>(),
        "values": if taxels.len() == TAXELS { taxels.iter().map(|v| v.round()).collect::<Vec<_>>() } else { Vec::new() },
    })
}

/// The picture as RGB8 pixels, `scale` pixels a cell: dark blue where no patch is, then black
/// (no pressure) through red to yellow (full scale and above). Returns (width, height, data).
pub fn rgb8(taxels: &[f64], scale: usize) -> (u32, u32, Vec<u8>) {
    let (w, h) = (WIDTH_CELLS * scale, HEIGHT_CELLS * scale);
    let mut data = vec![0u8; w * h * 3];
    for px in data.chunks_exact_mut(3) {
        px.copy_from_slice(&[20, 24, 48]);
    }
    for p in layout() {
        for k in 0..p.cols * p.rows {
            let v = taxels.get(p.first_taxel + k).copied().unwrap_or(0.0);
            let colour = heat(v / FULL_SCALE_COUNTS);
            let (cx, cy) = (p.x + k % p.cols, p.y + k / p.cols);
            // One pixel of border between cells, so the taxels read as taxels.
            for yy in cy * scale..(cy + 1) * scale - usize::from(scale > 2) {
                for xx in cx * scale..(cx + 1) * scale - usize::from(scale > 2) {
                    let i = (yy * w + xx) * 3;
                    data[i..i + 3].copy_from_slice(&colour);
                }
            }
        }
    }
    (w as u32, h as u32, data)
}

/// Black, red, yellow, white over 0..1 (the same ramp as the page's).
pub fn heat(x: f64) -> [u8; 3] {
    let x = if x.is_finite() { x.clamp(0.0, 1.0) } else { 0.0 };
    let c = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    [c(x * 3.0), c(x * 3.0 - 1.0), c(x * 3.0 - 2.0)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_taxel_has_its_own_cell_inside_the_picture() {
        let mut seen = vec![vec![false; WIDTH_CELLS]; HEIGHT_CELLS];
        let mut count = 0;
        for p in layout() {
            for k in 0..p.cols * p.rows {
                let (x, y) = (p.x + k % p.cols, p.y + k / p.cols);
                assert!(x < WIDTH_CELLS && y < HEIGHT_CELLS, "{} taxel {k} at {x},{y}", p.name);
                assert!(!seen[y][x], "{} taxel {k} overlaps another at {x},{y}", p.name);
                seen[y][x] = true;
                count += 1;
            }
        }
        assert_eq!(count, TAXELS);
    }

    #[test]
    fn the_baseline_is_each_taxels_lowest_z() {
        let mut b = AboveBaseline::default();
        let mut raw = vec![9000u16; 3 * TAXELS];
        raw[2] = 8000;
        assert_eq!(b.update(&raw)[..2], [0.0, 0.0]);
        raw[2] = 8600;
        raw[5] = 9900;
        assert_eq!(b.update(&raw)[..2], [600.0, 900.0]);
        assert_eq!(b.update(&raw[..10])[..2], [600.0, 900.0], "a short frame changes nothing");
    }

    #[test]
    fn a_pressed_thumb_tip_lights_its_cells_and_nothing_else() {
        let mut taxels = vec![0.0; TAXELS];
        let tip = layout().into_iter().find(|p| p.name == "thumb_tip").unwrap();
        taxels[tip.first_taxel] = FULL_SCALE_COUNTS;
        let (w, _, data) = rgb8(&taxels, 4);
        let at = |cx: usize, cy: usize| {
            let i = ((cy * 4 + 1) * w as usize + cx * 4 + 1) * 3;
            [data[i], data[i + 1], data[i + 2]]
        };
        assert_eq!(at(tip.x, tip.y), [255, 255, 255], "full scale is white");
        assert_eq!(at(tip.x + 1, tip.y), [0, 0, 0], "an unpressed taxel is black");
        assert_eq!(at(WIDTH_CELLS - 1, 0), [20, 24, 48], "no patch there");
        assert_eq!(heat(0.5), [255, 128, 0]);
    }
}
