//! `analyze cues`: can the cap's state be told from each input modality at the tick where an
//! opening attempt ends? The loop constraint makes the model decide "stop" or "retract" there
//! from what it senses then, so a modality that cannot tell opened from not-opened at that
//! tick cannot carry the decision.
//!
//! For every opening attempt (an `open` segment of a demonstration) the label is whether the
//! teacher stopped after it (`done`) or retracted; the features are one modality's values at
//! the switching tick (the segment's last), or their mean over the ticks after it. Each
//! modality gets a leave-one-out kernel ridge classifier (features centred and scaled as the
//! model's inputs are, a Gaussian kernel, closed-form LOO residuals, labels +-1).

use std::path::{Path, PathBuf};

use blindswitch_dataset::demo::{read_demo, Demo, DemoError};
use blindswitch_schemas::layout::{AXES, SKIN};
use blindswitch_schemas::SubTask;
use nalgebra::{DMatrix, DVector};
use plotters::prelude::*;

use crate::error::{AnalysisError, DrawError};

/// The input modalities the probe tries, in the model's naming.
pub const MODALITIES: [&str; 4] = ["joints", "torques", "whole tactile", "thumb tactile"];

/// Ticks after the switch that the "after" window averages (0.2 s at 10 Hz).
pub const AFTER_TICKS: usize = 2;
/// Ticks before the switch that the plot shows.
pub const PLOT_BEFORE: usize = 20;
/// Ridge strengths tried (the kernel's diagonal is 1).
const RIDGE_GRID: [f64; 9] = [1e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0, 10.0];

/// One opening attempt of a demonstration.
#[derive(Debug, Clone)]
pub struct Attempt {
    /// Demonstration name.
    pub demo: String,
    /// Index of the switching tick (the attempt's last tick) in the demonstration.
    pub switch: usize,
    /// True if the teacher stopped after it (the cap opened).
    pub opened: bool,
}

/// Leave-one-out accuracies of one modality.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CueAccuracy {
    /// At the switching tick.
    pub at_switch: f64,
    /// Mean over the switching tick and the `AFTER_TICKS` after it.
    pub after: f64,
}

/// The opening attempts of a demonstration.
pub fn attempts(demo: &Demo) -> Vec<Attempt> {
    let s = &demo.subtasks;
    (0..s.len())
        .filter(|&t| s[t] == SubTask::Open && s.get(t + 1).is_some_and(|n| *n != SubTask::Open))
        .map(|t| Attempt { demo: demo.name.clone(), switch: t, opened: s[t + 1] == SubTask::Done })
        .collect()
}

/// A modality's values at tick `t` of a demonstration (tactile: baseline-subtracted counts).
pub fn features(demo: &Demo, modality: usize, t: usize) -> Vec<f64> {
    let t = t.min(demo.ticks_ns.len().saturating_sub(1));
    match modality {
        0 => demo.joints[t].iter().map(|&v| f64::from(v)).collect(),
        1 => demo.torques[t].iter().map(|&v| f64::from(v)).collect(),
        2 => demo.tactile[t].iter().map(|&v| f64::from(v)).collect(),
        _ => SKIN
            .iter()
            .filter(|p| p.is_thumb())
            .flat_map(|p| p.value_range())
            .map(|v| f64::from(demo.tactile[t][v]))
            .collect(),
    }
}

/// How features are put on one scale before the classifier, as the model's inputs are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scale {
    /// Each feature over its range (joints, torques: the dataset's min-max per joint).
    PerFeature,
    /// Tactile counts over the clip (the dataset scales per patch and axis, not per taxel,
    /// so a taxel that only carries noise stays small).
    Counts,
}

/// The clip of baseline-subtracted tactile counts.
const CLIP_COUNTS: f64 = blindswitch_inputs::CLIP_COUNTS as f64;

/// Leave-one-out accuracy of a ridge classifier of `labels` (+-1) from the rows of `x`.
///
/// Features are centred and scaled by `scale` (constant ones contribute nothing); with the
/// Gaussian kernel `K_ij = exp(-|x_i - x_j|^2 / w)` (w the median squared distance) and
/// `A = (K + lambda I)^-1`, the leave-one-out prediction of sample i is
/// `y_i - (A y)_i / A_ii` (the closed form for ridge regression), classified by its sign;
/// lambda is the one of `RIDGE_GRID` whose leave-one-out squared error is smallest.
pub fn loo_accuracy(x: &[Vec<f64>], labels: &[bool], scale: Scale) -> f64 {
    let n = x.len();
    if n < 2 {
        return f64::NAN;
    }
    let d = x[0].len();
    let mut m = DMatrix::<f64>::zeros(n, d);
    for j in 0..d {
        let mean = x.iter().map(|r| r[j]).sum::<f64>() / n as f64;
        let (lo, hi) =
            x.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), r| (l.min(r[j]), h.max(r[j])));
        let unit = match scale {
            Scale::PerFeature => hi - lo,
            Scale::Counts => CLIP_COUNTS,
        };
        if unit > 1e-9 {
            for (i, r) in x.iter().enumerate() {
                m[(i, j)] = (r[j] - mean) / unit;
            }
        }
    }
    let y = DVector::from_iterator(n, labels.iter().map(|&o| if o { 1.0 } else { -1.0 }));
    // A Gaussian kernel of the scaled features, its width the median distance between
    // attempts: contact and no contact are clusters, not one direction.
    let gram = &m * m.transpose();
    let mut d2 = DMatrix::<f64>::zeros(n, n);
    for i in 0..n {
        for j in 0..n {
            d2[(i, j)] = (gram[(i, i)] + gram[(j, j)] - 2.0 * gram[(i, j)]).max(0.0);
        }
    }
    let mut off: Vec<f64> =
        (0..n).flat_map(|i| (0..i).map(move |j| (i, j))).map(|(i, j)| d2[(i, j)]).collect();
    off.sort_by(f64::total_cmp);
    let width = off.get(off.len() / 2).copied().unwrap_or(1.0).max(1e-12);
    let k = d2.map(|v| (-v / width).exp());
    let scale = 1.0;
    // The ridge strength with the smallest leave-one-out squared error (as scikit-learn's
    // RidgeClassifierCV chooses it), then the accuracy of its leave-one-out predictions.
    let mut best: Option<(f64, f64)> = None;
    for lambda in RIDGE_GRID {
        let mut a = k.clone();
        for i in 0..n {
            a[(i, i)] += lambda * scale;
        }
        let Some(inv) = a.try_inverse() else { continue };
        let alpha = &inv * &y;
        let residual: Vec<f64> = (0..n).map(|i| alpha[i] / inv[(i, i)]).collect();
        let press: f64 = residual.iter().map(|r| r * r).sum();
        let correct = (0..n).filter(|&i| (y[i] - residual[i]) * y[i] > 0.0).count();
        if best.is_none_or(|(p, _)| press < p) {
            best = Some((press, correct as f64 / n as f64));
        }
    }
    best.map_or(f64::NAN, |(_, accuracy)| accuracy)
}

/// The probe's result over a set of demonstrations.
#[derive(Debug, Clone)]
pub struct CueReport {
    /// Every opening attempt.
    pub attempts: Vec<Attempt>,
    /// Accuracy per modality, in [`MODALITIES`] order.
    pub accuracy: [CueAccuracy; 4],
}

/// Runs the probe on demonstrations.
pub fn probe(demos: &[Demo]) -> CueReport {
    let mut rows: Vec<(&Demo, Attempt)> = Vec::new();
    for d in demos {
        rows.extend(attempts(d).into_iter().map(|a| (d, a)));
    }
    let labels: Vec<bool> = rows.iter().map(|(_, a)| a.opened).collect();
    let accuracy = std::array::from_fn(|m| {
        let at: Vec<Vec<f64>> = rows.iter().map(|(d, a)| features(d, m, a.switch)).collect();
        let after: Vec<Vec<f64>> = rows
            .iter()
            .map(|(d, a)| {
                let mut sum = features(d, m, a.switch);
                for k in 1..=AFTER_TICKS {
                    for (s, v) in sum.iter_mut().zip(features(d, m, a.switch + k)) {
                        *s += v;
                    }
                }
                sum.iter().map(|s| s / (AFTER_TICKS + 1) as f64).collect()
            })
            .collect();
        let scale = if m < 2 { Scale::PerFeature } else { Scale::Counts };
        CueAccuracy {
            at_switch: loo_accuracy(&at, &labels, scale),
            after: loo_accuracy(&after, &labels, scale),
        }
    });
    CueReport { attempts: rows.into_iter().map(|(_, a)| a).collect(), accuracy }
}

/// The demonstrations of a folder that read, and those that did not with why.
#[derive(Debug, Default)]
pub struct Demos {
    /// The demonstrations read.
    pub demos: Vec<Demo>,
    /// Each sidecar that did not read (an incomplete recording, a bad sidecar), skipped.
    pub skipped: Vec<(PathBuf, DemoError)>,
}

/// Reads every kept demonstration of a folder (sidecars `*.json`, not `collection.json`); an
/// error if none reads.
pub fn read_demos(dir: &Path) -> Result<Demos, AnalysisError> {
    let paths = blindswitch_dataset::demo::sidecars(dir)
        .map_err(|source| AnalysisError::DemosFolder { dir: dir.to_owned(), source })?;
    let mut read = Demos::default();
    for p in paths {
        match read_demo(&p) {
            Ok(d) => read.demos.push(d),
            Err(e) => read.skipped.push((p, e)),
        }
    }
    if read.demos.is_empty() {
        return Err(AnalysisError::NoDemos { dir: dir.to_owned() });
    }
    Ok(read)
}

/// Total normal (z) counts over the thumb's taxels at tick `t`.
pub fn thumb_pressure(demo: &Demo, t: usize) -> f64 {
    let t = t.min(demo.ticks_ns.len().saturating_sub(1));
    SKIN.iter()
        .filter(|p| p.is_thumb())
        .flat_map(|p| p.value_range().step_by(AXES))
        .map(|v| f64::from(demo.tactile[t][v + 2]).max(0.0))
        .sum()
}

/// [`plot`]'s figure: how many attempts each curve averages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CuePlot {
    /// Attempts that opened the cap.
    pub opened: usize,
    /// Attempts that did not.
    pub not_opened: usize,
}

/// Plots the mean thumb pressure around the switching tick, opened vs not, with +-1 sd.
pub fn plot(demos: &[Demo], report: &CueReport, png: &Path) -> Result<CuePlot, AnalysisError> {
    let span = PLOT_BEFORE + 1 + AFTER_TICKS;
    let mut curves: [(Vec<f64>, Vec<f64>, usize); 2] =
        [(vec![0.0; span], vec![0.0; span], 0), (vec![0.0; span], vec![0.0; span], 0)];
    for a in &report.attempts {
        let Some(d) = demos.iter().find(|d| d.name == a.demo) else { continue };
        let c = &mut curves[usize::from(a.opened)];
        c.2 += 1;
        for k in 0..span {
            let t = (a.switch + k).checked_sub(PLOT_BEFORE);
            let v = t.map_or(0.0, |t| thumb_pressure(d, t));
            c.0[k] += v;
            c.1[k] += v * v;
        }
    }
    let stats: Vec<(Vec<f64>, Vec<f64>)> = curves
        .iter()
        .map(|(s, s2, n)| {
            let n = (*n).max(1) as f64;
            let mean: Vec<f64> = s.iter().map(|v| v / n).collect();
            let sd = s2.iter().zip(&mean).map(|(v, m)| (v / n - m * m).max(0.0).sqrt()).collect();
            (mean, sd)
        })
        .collect();
    draw(&stats, [curves[0].2, curves[1].2], png).map_err(AnalysisError::plot(png))?;
    Ok(CuePlot { opened: curves[1].2, not_opened: curves[0].2 })
}

/// Each curve's (mean, sd) per tick, not opened then opened, with its attempt count.
fn draw(stats: &[(Vec<f64>, Vec<f64>)], counts: [usize; 2], png: &Path) -> Result<(), DrawError> {
    let span = PLOT_BEFORE + 1 + AFTER_TICKS;
    let top = stats.iter().flat_map(|(m, s)| m.iter().zip(s).map(|(a, b)| a + b)).fold(1.0, f64::max) * 1.1;
    blindswitch_figures::init()?;
    let t = |k: usize| (k as f64 - PLOT_BEFORE as f64) * 0.1;
    let root = BitMapBackend::new(png, (1000, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("thumb pressure around the end of an opening attempt", blindswitch_figures::title())
        .margin(14)
        .x_label_area_size(48)
        .y_label_area_size(80)
        .build_cartesian_2d(t(0)..t(span - 1), 0.0..top)?;
    blindswitch_figures::axes(
        &mut chart,
        Some("time from the switching tick (s)"),
        "thumb z counts (sum over 62 taxels)",
    )?;
    chart.draw_series(std::iter::once(PathElement::new(vec![(0.0, 0.0), (0.0, top)], BLACK.mix(0.5))))?;
    let colours = [RGBColor(200, 40, 40), RGBColor(30, 110, 200)];
    for (i, (mean, sd)) in stats.iter().enumerate() {
        let band: Vec<(f64, f64)> = (0..span)
            .map(|k| (t(k), mean[k] + sd[k]))
            .chain((0..span).rev().map(|k| (t(k), (mean[k] - sd[k]).max(0.0))))
            .collect();
        chart.draw_series(std::iter::once(Polygon::new(band, colours[i].mix(0.15))))?;
        let colour = colours[i];
        let what = if i == 1 { "opened" } else { "not opened" };
        chart
            .draw_series(LineSeries::new((0..span).map(|k| (t(k), mean[k])), colour.stroke_width(2)))?
            .label(format!("{what}: mean +- 1 sd of {} attempts", counts[i]))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3)));
    }
    blindswitch_figures::legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_separable_cue_is_found_and_noise_is_not() {
        // 40 samples, 30 noise features; in the first set feature 0 carries the label.
        let mut state = 12345u64;
        let mut noise = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 33) as f64 / (1u64 << 31) as f64) - 0.5
        };
        let labels: Vec<bool> = (0..40).map(|i| i % 3 == 0).collect();
        let informative: Vec<Vec<f64>> = labels
            .iter()
            .map(|&o| {
                (0..30)
                    .map(|j| if j == 0 { (if o { 2.0 } else { -2.0 }) + 0.3 * noise() } else { noise() })
                    .collect()
            })
            .collect();
        let blind: Vec<Vec<f64>> = labels.iter().map(|_| (0..30).map(|_| noise()).collect()).collect();
        assert_eq!(loo_accuracy(&informative, &labels, Scale::PerFeature), 1.0);
        let chance = loo_accuracy(&blind, &labels, Scale::PerFeature);
        assert!(chance < 0.8, "noise classified at {chance}");
    }
}
