//! How the LSTM's hidden state moves (the paper's Fig. 8): the hidden states of the training
//! demonstrations, run teacher-forced, on their first two principal components, coloured by
//! sub-task.

use std::path::{Path, PathBuf};

use blindswitch_dataset::Dataset;
use blindswitch_model::Model;
use plotters::prelude::*;

use crate::error::{AnalysisError, DrawError};
use crate::plot::{subtask_index, STRONG, SUBTASKS};
use crate::run_split;

/// [`pca`]'s plot and what it holds.
#[derive(Debug, Clone, PartialEq)]
pub struct HiddenStates {
    /// The PNG.
    pub png: PathBuf,
    /// The model's name.
    pub model: String,
    /// Hidden states plotted (one a labelled tick of a training demonstration).
    pub points: usize,
}

/// The first two principal components of the rows of `x` (`n` rows of `d`): the mean and
/// the eigenvectors of the covariance with the two largest eigenvalues (nalgebra's symmetric
/// eigendecomposition), each with its largest component positive so the plot's orientation
/// does not flip between runs.
fn principal_components(x: &[f32], d: usize) -> (Vec<f64>, [Vec<f64>; 2]) {
    let n = (x.len() / d).max(1);
    let rows = nalgebra::DMatrix::from_row_iterator(n, d, x.iter().take(n * d).map(|v| f64::from(*v)));
    let mean = rows.row_mean();
    let centred = nalgebra::DMatrix::from_fn(n, d, |r, c| rows[(r, c)] - mean[c]);
    let cov = centred.transpose() * &centred / n as f64;
    let eigen = nalgebra::SymmetricEigen::new(cov);
    let mut order: Vec<usize> = (0..d).collect();
    order.sort_by(|&a, &b| eigen.eigenvalues[b].total_cmp(&eigen.eigenvalues[a]));
    let component = |k: usize| -> Vec<f64> {
        let v: Vec<f64> =
            order.get(k).map_or(vec![0.0; d], |&c| eigen.eigenvectors.column(c).iter().copied().collect());
        let largest = v.iter().copied().fold(0.0f64, |m, x| if x.abs() > m.abs() { x } else { m });
        v.into_iter().map(|x| if largest < 0.0 { -x } else { x }).collect()
    };
    (mean.iter().copied().collect(), [component(0), component(1)])
}

/// Plots the hidden states of the model at `model_path` over the training split of the
/// dataset in `dataset` on their first two principal components.
pub fn pca(model_path: &Path, dataset: &Path, png: &Path) -> Result<HiddenStates, AnalysisError> {
    let model = Model::load(model_path)?;
    let data = Dataset::open(dataset)?;
    let split = &data.train;
    let (hidden, _) = run_split(&model, split);
    let h_n = model.meta.lstm.hidden;
    let mut rows = Vec::new();
    let mut labels = Vec::new();
    for (s, d) in split.split.demos.iter().enumerate() {
        for seg in &d.segments {
            for t in seg.start..=seg.end.min(d.length - 1) {
                rows.extend_from_slice(&hidden[(t * split.n + s) * h_n..(t * split.n + s + 1) * h_n]);
                labels.push(subtask_index(&seg.subtask));
            }
        }
    }
    let (mean, pcs) = principal_components(&rows, h_n);
    let points: Vec<(f64, f64, usize)> = rows
        .chunks_exact(h_n)
        .zip(&labels)
        .map(|(r, l)| {
            let p = |c: &Vec<f64>| {
                r.iter().zip(c).zip(&mean).map(|((v, c), m)| (f64::from(*v) - m) * c).sum::<f64>()
            };
            (p(&pcs[0]), p(&pcs[1]), *l)
        })
        .collect();
    draw(&points, &model.meta.name, png).map_err(AnalysisError::plot(png))?;
    Ok(HiddenStates { png: png.to_owned(), model: model.meta.name.clone(), points: points.len() })
}

/// The points (PC1, PC2, sub-task) as a scatter plot, a colour a sub-task.
fn draw(points: &[(f64, f64, usize)], model: &str, png: &Path) -> Result<(), DrawError> {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y, _) in points {
        (x0, x1, y0, y1) = (x0.min(*x), x1.max(*x), y0.min(*y), y1.max(*y));
    }
    blindswitch_figures::init()?;
    let pad = |lo: f64, hi: f64| {
        let m = 0.05 * (hi - lo).max(1e-9);
        (lo - m)..(hi + m)
    };
    let root = BitMapBackend::new(png, (900, 820)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{model}: LSTM hidden states of the training demonstrations"),
            blindswitch_figures::title(),
        )
        .margin(14)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(pad(x0, x1), pad(y0, y1))?;
    blindswitch_figures::axes(&mut chart, Some("principal component 1"), "principal component 2")?;
    for (k, subtask) in SUBTASKS.iter().enumerate() {
        let colour = STRONG[k];
        chart
            .draw_series(
                points.iter().filter(|p| p.2 == k).map(|(x, y, _)| Circle::new((*x, *y), 3, colour.filled())),
            )?
            .label(subtask.name())
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, colour.filled()));
    }
    blindswitch_figures::legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn principal_components_are_the_covariance_axes_of_largest_spread() {
        // Points along (1, 1, 0) with a smaller spread along (1, -1, 0) and a little along z.
        let mut x = Vec::new();
        for k in 0..200 {
            let t = (k as f32 * 0.37).sin() * 3.0;
            let u = (k as f32 * 1.13).cos();
            let w = (k as f32 * 2.71).sin() * 0.1;
            x.extend_from_slice(&[5.0 + t + u, -2.0 + t - u, 1.0 + w]);
        }
        let (mean, [pc1, pc2]) = principal_components(&x, 3);
        let expect_mean = [5.0, -2.0, 1.0];
        for (m, e) in mean.iter().zip(expect_mean) {
            assert!((m - e).abs() < 0.1, "mean {mean:?}");
        }
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let close = |v: &[f64], e: [f64; 3]| v.iter().zip(e).all(|(a, b)| (a - b).abs() < 0.05);
        assert!(close(&pc1, [s, s, 0.0]), "PC1 {pc1:?}");
        assert!(close(&pc2, [s, -s, 0.0]) || close(&pc2, [-s, s, 0.0]), "PC2 {pc2:?}");
        let dot: f64 = pc1.iter().zip(&pc2).map(|(a, b)| a * b).sum();
        assert!(dot.abs() < 1e-9, "orthogonal");
    }
}
