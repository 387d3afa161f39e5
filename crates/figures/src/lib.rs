//! What every figure blindswitch writes shares, so that a PNG can go into a paper or a lab
//! notebook as it is: a title, axis labels with units, tick labels and a legend, all drawn in
//! the picture in a font the project ships (DejaVu Sans, `fonts/`, its licence beside it), so
//! a figure reads the same on a machine without fonts.
//!
//! Call [`init`] once before drawing text; the plotting code itself stays plain plotters.

use std::sync::OnceLock;

use plotters::chart::{ChartContext, SeriesLabelPosition};
use plotters::coord::cartesian::Cartesian2d;
use plotters::coord::ranged1d::{Ranged, ValueFormatter};
use plotters::coord::CoordTranslate;
use plotters::drawing::DrawingAreaErrorKind;
use plotters::prelude::DrawingBackend;
use plotters::style::{Color, FontStyle, IntoFont, RGBColor, TextStyle, BLACK, WHITE};

/// The font family every figure uses (registered by [`init`]).
pub const FONT: &str = "sans-serif";

/// DejaVu Sans, the font shipped with the crate.
static DEJAVU_SANS: &[u8] = include_bytes!("../fonts/DejaVuSans.ttf");

/// The shipped font could not be registered.
#[derive(Debug, thiserror::Error)]
#[error("the figure font (DejaVu Sans, built in) could not be loaded")]
pub struct FontError;

/// Registers the shipped font for [`FONT`]; later calls do nothing.
pub fn init() -> Result<(), FontError> {
    static DONE: OnceLock<bool> = OnceLock::new();
    let ok = *DONE.get_or_init(|| {
        [FontStyle::Normal, FontStyle::Bold]
            .into_iter()
            .all(|style| plotters::style::register_font(FONT, style, DEJAVU_SANS).is_ok())
    });
    if ok {
        Ok(())
    } else {
        Err(FontError)
    }
}

/// A figure's title.
pub fn title() -> TextStyle<'static> {
    (FONT, 22).into_font().into()
}

/// Axis labels and legends.
pub fn label() -> TextStyle<'static> {
    (FONT, 16).into_font().into()
}

/// Tick labels and notes.
pub fn small() -> TextStyle<'static> {
    (FONT, 13).into_font().into()
}

/// Draws a chart's axes: tick labels, light grid lines and what each axis shows, with its
/// unit (`None` leaves an axis undescribed, e.g. the upper panels of a stack).
pub fn axes<DB, XT, YT, X, Y>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<X, Y>>,
    x_desc: Option<&str>,
    y_desc: &str,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>>
where
    DB: DrawingBackend,
    X: Ranged<ValueType = XT> + ValueFormatter<XT>,
    Y: Ranged<ValueType = YT> + ValueFormatter<YT>,
{
    let mut mesh = chart.configure_mesh();
    mesh.y_desc(y_desc)
        .axis_desc_style(label())
        .label_style(small())
        .light_line_style(RGBColor(240, 240, 240));
    if let Some(x) = x_desc {
        mesh.x_desc(x);
    }
    mesh.draw()
}

/// Draws the legend of a chart's labelled series in a framed box at `position`.
pub fn legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(label())
        .draw()
}

#[cfg(test)]
mod tests {
    use plotters::prelude::*;

    #[test]
    fn text_is_drawn_in_the_shipped_font() {
        super::init().unwrap();
        super::init().unwrap();
        let mut pixels = vec![255u8; 200 * 60 * 3];
        {
            let root = BitMapBackend::with_buffer(&mut pixels, (200, 60)).into_drawing_area();
            root.draw(&Text::new("Table I", (10, 10), super::title())).unwrap();
            root.present().unwrap();
        }
        let inked = pixels.chunks(3).filter(|p| p[0] < 128).count();
        assert!(inked > 100, "the title left {inked} dark pixels");
    }
}
