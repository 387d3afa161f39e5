//! How much of each variant's success survives a worse sensor: Table I's complete success (and
//! its opening rate) at several imperfection levels (`--set world.imperfection_level=L`, one
//! results database a level), pooled over each variant's seeds, as a table and a plot.

use std::path::{Path, PathBuf};

use blindswitch_results::store::Store;
use blindswitch_results::table;
use blindswitch_schemas::control::ResultsFilter;
use plotters::prelude::*;

use crate::error::{AnalysisError, DrawError};

/// One level's results: `LEVEL=PATH` on the command line.
#[derive(Debug, Clone, PartialEq)]
pub struct Level {
    /// The imperfection level the database was evaluated at.
    pub level: f64,
    /// Its results database.
    pub db: PathBuf,
}

impl std::str::FromStr for Level {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (level, db) = s
            .split_once('=')
            .ok_or_else(|| format!("{s:?} is not LEVEL=PATH (e.g. 2=results/level2.sqlite)"))?;
        let level: f64 = level.trim().parse().map_err(|e| format!("level {level:?} in {s:?}: {e}"))?;
        if !level.is_finite() || level < 0.0 {
            return Err(format!("level {level} in {s:?} is not a level (0 or more)"));
        }
        Ok(Self { level, db: PathBuf::from(db) })
    }
}

/// Complete success of one variant on one object set at one level, pooled over its seeds.
#[derive(Debug, Clone, PartialEq)]
struct Point {
    level: f64,
    /// (successes, trials) on the trained bottles, then the untrained ones.
    complete: [(usize, usize); 2],
    /// (opened, trials) likewise: complete or partial.
    opened: [(usize, usize); 2],
    models: usize,
}

/// [`sensitivity`]'s table and plot.
#[derive(Debug, Clone, PartialEq)]
pub struct Sensitivity {
    /// The table in Markdown: one row a variant and level, in brackets the 95% Wilson
    /// interval.
    pub markdown: String,
    /// The plot.
    pub png: PathBuf,
}

/// Reads every level's database (the trials of `protocol`), pools each variant's models and
/// writes the plot: complete success (solid) and opening (dashed) against the level, per
/// variant and object set.
pub fn sensitivity(levels: &[Level], protocol: &str, png: &Path) -> Result<Sensitivity, AnalysisError> {
    if levels.is_empty() {
        return Err(AnalysisError::NoLevels);
    }
    let mut by_variant: Vec<(String, Vec<Point>)> = Vec::new();
    for l in levels {
        let rows = Store::open_existing(&l.db)
            .and_then(|s| s.query(&ResultsFilter::default()))
            .map_err(|source| AnalysisError::Results { level: l.level, db: l.db.clone(), source })?;
        let rows: Vec<_> = rows.into_iter().filter(|r| r.protocol == protocol).collect();
        if rows.is_empty() {
            return Err(AnalysisError::NoTrials {
                level: l.level,
                db: l.db.clone(),
                protocol: protocol.to_owned(),
            });
        }
        for p in table::pooled(&table::table(&rows)) {
            let [tc, to, uc, uo] = p.counts();
            let point =
                Point { level: l.level, complete: [tc, uc], opened: [to, uo], models: p.models.len() };
            match by_variant.iter_mut().find(|(v, _)| *v == p.variant) {
                Some((_, points)) => points.push(point),
                None => by_variant.push((p.variant, vec![point])),
            }
        }
    }
    for (_, points) in &mut by_variant {
        points.sort_by(|a, b| a.level.total_cmp(&b.level));
    }
    plot(&by_variant, png).map_err(AnalysisError::plot(png))?;
    Ok(Sensitivity { markdown: render(&by_variant), png: png.to_owned() })
}

/// `n` of `of` in percent (0 without trials).
fn percent((n, of): (usize, usize)) -> f64 {
    100.0 * n as f64 / of.max(1) as f64
}

fn cell((n, of): (usize, usize)) -> String {
    match table::wilson_95(n, of) {
        Some((lo, hi)) => {
            format!("{:.1}% ({n}/{of}) [{:.1}-{:.1}]", percent((n, of)), 100.0 * lo, 100.0 * hi)
        }
        None => "-".into(),
    }
}

/// The table in Markdown: one row a variant and level.
fn render(by_variant: &[(String, Vec<Point>)]) -> String {
    let mut out = String::from(
        "| variant | level | models | trained complete | trained opened | untrained complete | untrained opened |\n\
         |---|---|---|---|---|---|---|\n",
    );
    for (variant, points) in by_variant {
        for p in points {
            out.push_str(&format!(
                "| {variant} | {} | {} | {} | {} | {} | {} |\n",
                p.level,
                p.models,
                cell(p.complete[0]),
                cell(p.opened[0]),
                cell(p.complete[1]),
                cell(p.opened[1])
            ));
        }
    }
    out.push_str("\nPooled over each variant's models; in brackets the 95% Wilson interval.\n");
    out
}

const COLOURS: [RGBColor; 4] =
    [RGBColor(200, 30, 30), RGBColor(230, 140, 0), RGBColor(30, 90, 200), RGBColor(20, 150, 80)];

fn plot(by_variant: &[(String, Vec<Point>)], png: &Path) -> Result<(), DrawError> {
    blindswitch_figures::init()?;
    let top = by_variant.iter().flat_map(|(_, p)| p.iter().map(|p| p.level)).fold(0.0, f64::max).max(1.0);
    let root = BitMapBackend::new(png, (1200, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((1, 2));
    for (set, (area, name)) in panels.iter().zip(["trained bottles", "untrained bottles"]).enumerate() {
        let mut chart = ChartBuilder::on(area)
            .caption(format!("{name}: complete (solid), opened (dashed)"), blindswitch_figures::title())
            .margin(14)
            .x_label_area_size(48)
            .y_label_area_size(64)
            .build_cartesian_2d(-0.1..top + 0.1, 0.0..100.0)?;
        blindswitch_figures::axes(&mut chart, Some("imperfection level (0 ideal, 1 nominal)"), "trials (%)")?;
        for (k, (variant, points)) in by_variant.iter().enumerate() {
            let colour = COLOURS[k % COLOURS.len()];
            // Variants side by side at each level, so their intervals do not hide each other.
            let x = |p: &Point| p.level + 0.03 * (k as f64 - 1.5);
            let rate = |p: &Point| percent(p.complete[set]);
            chart
                .draw_series(LineSeries::new(points.iter().map(|p| (x(p), rate(p))), colour.stroke_width(2)))?
                .label(format!("variant {variant}"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3)));
            // The 95% interval as a bar with caps.
            chart.draw_series(points.iter().filter_map(|p| {
                let (lo, hi) = table::wilson_95(p.complete[set].0, p.complete[set].1)?;
                let (x, w) = (x(p), 0.012);
                Some(PathElement::new(
                    vec![
                        (x - w, 100.0 * lo),
                        (x + w, 100.0 * lo),
                        (x, 100.0 * lo),
                        (x, 100.0 * hi),
                        (x - w, 100.0 * hi),
                        (x + w, 100.0 * hi),
                    ],
                    colour.stroke_width(1),
                ))
            }))?;
            chart.draw_series(points.iter().map(|p| Circle::new((x(p), rate(p)), 4, colour.filled())))?;
            // Opened (complete or partial): where it stays up and complete falls, the hand
            // opened the cap but was not seen to come to rest.
            let opened = |p: &Point| percent(p.opened[set]);
            chart.draw_series(DashedLineSeries::new(
                points.iter().map(|p| (x(p), opened(p))),
                6,
                4,
                colour.stroke_width(1),
            ))?;
        }
        blindswitch_figures::legend(&mut chart, SeriesLabelPosition::LowerLeft)?;
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_level_reads_as_level_equals_path_and_a_bad_one_says_why() {
        let l: Level = "2=results/level2.sqlite".parse().unwrap();
        assert_eq!(l, Level { level: 2.0, db: "results/level2.sqlite".into() });
        assert!("results.sqlite".parse::<Level>().unwrap_err().contains("LEVEL=PATH"));
        assert!("-1=x".parse::<Level>().unwrap_err().contains("not a level"));
        assert!("two=x".parse::<Level>().unwrap_err().contains("level \"two\""));
    }

    #[test]
    fn the_table_pools_and_intervals_each_level() {
        let points = vec![
            Point { level: 0.0, complete: [(32, 32), (30, 36)], opened: [(32, 32), (33, 36)], models: 3 },
            Point { level: 2.0, complete: [(16, 32), (0, 36)], opened: [(30, 32), (20, 36)], models: 3 },
        ];
        let text = render(&[("I".into(), points)]);
        let row0 = "| I | 0 | 3 | 100.0% (32/32) [89.3-100.0] | 100.0% (32/32) [89.3-100.0] | 83.3% (30/36)";
        assert!(text.contains(row0), "{text}");
        let row2 = "| I | 2 | 3 | 50.0% (16/32) [33.6-66.4] | 93.8% (30/32) [79.9-98.3] | 0.0% (0/36) [0.0-9.6] | 55.6% (20/36)";
        assert!(text.contains(row2), "{text}");
    }
}
