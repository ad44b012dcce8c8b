//! The plot of a benchmark run: one panel per environment, each algorithm's evaluation
//! curve averaged over seeds, drawn with plotters' SVG backend.

use plotters::prelude::*;

use super::ZooError;
use super::cells::{Solved, ZooCell};
use super::report::{Finished, thousands};

/// Sums of evaluation means and their counts, by step.
type SumsByStep = std::collections::BTreeMap<u64, (f64, u32)>;

/// The mean over seeds of each algorithm's curve on `env`, by step.
fn mean_curves(env: &str, finished: &[Finished]) -> Vec<(String, Vec<(f64, f64)>)> {
    let mut algos: Vec<(String, SumsByStep)> = Vec::new();
    for f in finished.iter().filter(|f| f.plan.cell.env == env) {
        let Ok(r) = &f.outcome else { continue };
        let name = f.plan.cell.algo.name().to_owned();
        let i = match algos.iter().position(|(a, _)| *a == name) {
            Some(i) => i,
            None => {
                algos.push((name, Default::default()));
                algos.len() - 1
            }
        };
        for p in &r.curve {
            let e = algos[i].1.entry(p.step).or_insert((0.0, 0));
            *e = (e.0 + p.mean, e.1 + 1);
        }
    }
    algos
        .into_iter()
        .map(|(a, by_step)| {
            let pts = by_step
                .into_iter()
                .map(|(s, (sum, n))| (s as f64, sum / f64::from(n)))
                .collect();
            (a, pts)
        })
        .collect()
}

fn algo_color(algo: &str) -> RGBColor {
    match algo {
        "sac" => RGBColor(31, 119, 180),
        "td3" => RGBColor(214, 39, 40),
        "ddpg" => RGBColor(44, 160, 44),
        _ => RGBColor(255, 127, 14),
    }
}

/// One panel per environment: each algorithm's mean evaluation return over seeds against env
/// steps, with the solved threshold where it is a return.
pub fn curves_svg(cells: &[&'static ZooCell], finished: &[Finished]) -> Result<String, ZooError> {
    let plot = |e: &dyn std::fmt::Display| ZooError::Plot(e.to_string());
    let mut envs: Vec<&'static ZooCell> = Vec::new();
    for c in cells {
        if !envs.iter().any(|e| e.env == c.env) {
            envs.push(c);
        }
    }
    let cols = envs.len().clamp(1, 2);
    let rows = envs.len().div_ceil(cols).max(1);
    let mut svg = String::new();
    {
        let size = (560 * cols as u32, 380 * rows as u32);
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot(&e))?;
        for (area, cell) in root.split_evenly((rows, cols)).iter().zip(&envs) {
            let curves = mean_curves(cell.env, finished);
            let threshold = match cell.solved_threshold {
                Solved::Return(r) => Some(r),
                Solved::Success(_) => None,
            };
            let ys = curves.iter().flat_map(|(_, p)| p.iter().map(|(_, y)| *y));
            let (lo, hi) = ys
                .chain(threshold)
                .fold((f64::MAX, f64::MIN), |(lo, hi), y| (lo.min(y), hi.max(y)));
            let (lo, hi) = if lo <= hi { (lo, hi) } else { (-1.0, 1.0) };
            // A flat curve (or only the threshold) still gets a readable span.
            let pad = ((hi - lo) * 0.05)
                .max(0.05 * lo.abs().max(hi.abs()))
                .max(1.0);
            let span = hi - lo + 2.0 * pad;
            let decimals = if span >= 50.0 {
                0
            } else if span >= 5.0 {
                1
            } else {
                2
            };
            // The budget run, so a panel without evaluations still has its axis.
            let budget = finished
                .iter()
                .filter(|f| f.plan.cell.env == cell.env)
                .map(|f| f.plan.budget as f64);
            let x_max = curves
                .iter()
                .flat_map(|(_, p)| p.iter().map(|(x, _)| *x))
                .chain(budget)
                .fold(1.0, f64::max);
            let mut chart = ChartBuilder::on(area)
                .caption(cell.env, ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(36)
                .y_label_area_size(56)
                .build_cartesian_2d(0.0..x_max * 1.02, (lo - pad)..(hi + pad))
                .map_err(|e| plot(&e))?;
            chart
                .configure_mesh()
                .x_desc("env steps")
                .y_desc("evaluation mean return")
                .x_labels(6)
                .x_label_formatter(&|x| thousands(x.round() as u64))
                .y_label_formatter(&|y| format!("{y:.decimals$}"))
                .draw()
                .map_err(|e| plot(&e))?;
            if let Some(t) = threshold {
                let grey = RGBColor(150, 150, 150);
                chart
                    .draw_series(LineSeries::new([(0.0, t), (x_max, t)], grey))
                    .map_err(|e| plot(&e))?
                    .label(format!("solved ({t})"))
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], grey));
            }
            for (algo, points) in curves {
                let color = algo_color(&algo);
                // A dot at each evaluation: a curve of one point (a PPO run of one rollout)
                // is no line at all.
                let dots = points.iter().map(|&p| Circle::new(p, 2, color.filled()));
                chart.draw_series(dots).map_err(|e| plot(&e))?;
                chart
                    .draw_series(LineSeries::new(points, color.stroke_width(2)))
                    .map_err(|e| plot(&e))?
                    .label(algo)
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color));
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::LowerRight)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| plot(&e))?;
        }
        root.present().map_err(|e| plot(&e))?;
    }
    Ok(svg)
}
