//! The statistics of the report, as pure functions over evaluation curves.
//!
//! - **final**: a run's last evaluation (the one the learner runs when the budget is spent).
//! - **AUC**: the area under a run's evaluation curve divided by the environment steps it
//!   spans (trapezoid rule over `(env_steps, eval_return)`, from the first evaluation to the
//!   last): the curve's mean return over training, in return units, each evaluation weighted
//!   by the steps around it. A run with one evaluation has that evaluation as its AUC. Higher
//!   is better, like the return; it rewards learning early as well as ending high.
//! - **mean ± std over seeds**: the sample standard deviation (`n − 1`), 0 with one seed.
//! - **mean curve**: curves are aligned across seeds by evaluation index (evaluations are
//!   triggered by the step count, so the i-th of every seed falls within a few steps of the
//!   same count); a point's x is the seeds' mean step count; the curve has as many points as
//!   the shortest seed's. **best** is the highest point of the mean curve.

use super::cell::EvalPoint;

/// Mean and sample standard deviation (`n − 1`; 0 for one value). `None` for no values.
pub fn mean_std(xs: &[f64]) -> Option<(f64, f64)> {
    if xs.is_empty() {
        return None;
    }
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = if xs.len() > 1 { xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    Some((mean, var.sqrt()))
}

/// The normalised area under a curve (see the module docs). `None` for an empty curve.
pub fn auc(curve: &[EvalPoint]) -> Option<f64> {
    let (first, last) = (curve.first()?, curve.last()?);
    let span = last.env_steps - first.env_steps;
    if curve.len() == 1 || span <= 0.0 {
        return Some(curve.iter().map(|p| p.eval_return).sum::<f64>() / curve.len() as f64);
    }
    let area: f64 = curve
        .windows(2)
        .map(|w| (w[1].env_steps - w[0].env_steps) * (w[0].eval_return + w[1].eval_return) / 2.0)
        .sum();
    Some(area / span)
}

/// One point of a mean curve over seeds.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct MeanPoint {
    pub env_steps: f64,
    pub mean: f64,
    pub std: f64,
}

/// The mean curve over seeds (see the module docs).
pub fn mean_curve(curves: &[&[EvalPoint]]) -> Vec<MeanPoint> {
    let n_points = curves.iter().map(|c| c.len()).min().unwrap_or(0);
    (0..n_points)
        .map(|i| {
            let steps: Vec<f64> = curves.iter().map(|c| c[i].env_steps).collect();
            let rets: Vec<f64> = curves.iter().map(|c| c[i].eval_return).collect();
            let (mean, std) = mean_std(&rets).expect("at least one curve");
            MeanPoint { env_steps: mean_std(&steps).expect("at least one curve").0, mean, std }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(x: f64, y: f64) -> EvalPoint {
        EvalPoint { env_steps: x, eval_return: y, eval_return_std: 0.0 }
    }

    #[test]
    fn mean_std_is_the_sample_one() {
        assert_eq!(mean_std(&[]), None);
        assert_eq!(mean_std(&[3.0]), Some((3.0, 0.0)));
        let (m, s) = mean_std(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(m, 2.5);
        assert!((s - (5.0f64 / 3.0).sqrt()).abs() < 1e-12, "{s}");
    }

    #[test]
    fn auc_is_the_trapezoid_mean_over_the_evaluated_span() {
        assert_eq!(auc(&[]), None);
        assert_eq!(auc(&[p(1000.0, -4.0)]), Some(-4.0));
        // A straight line from -10 to 0 over 1000..3000: mean -5, whatever the spacing.
        assert_eq!(auc(&[p(1000.0, -10.0), p(3000.0, 0.0)]), Some(-5.0));
        assert_eq!(auc(&[p(1000.0, -10.0), p(1500.0, -7.5), p(3000.0, 0.0)]), Some(-5.0));
        // Unequal spacing weights each point by the steps around it: 1000 steps at -10..-10,
        // then 3000 steps at -10..0: (1000·-10 + 3000·-5) / 4000.
        assert_eq!(auc(&[p(0.0, -10.0), p(1000.0, -10.0), p(4000.0, 0.0)]), Some(-6.25));
    }

    #[test]
    fn the_mean_curve_is_as_long_as_the_shortest_seed() {
        let a = [p(1000.0, -10.0), p(2000.0, -6.0), p(3000.0, -2.0)];
        let b = [p(1004.0, -8.0), p(2004.0, -4.0)];
        let curve = mean_curve(&[&a, &b]);
        assert_eq!(curve.len(), 2);
        assert_eq!(curve[0].env_steps, 1002.0);
        assert_eq!(curve[0].mean, -9.0);
        assert!((curve[1].std - 2.0f64.sqrt()).abs() < 1e-12);
    }
}
