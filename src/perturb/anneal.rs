//! Dual annealing (generalised simulated annealing, Tsallis & Stariolo 1996; Xiang et al. 1997) over a
//! box, with a local pattern search on improvements and an early stop when the cost reaches a target.
//!
//! Visiting distribution: the distorted Cauchy–Lorentz law of GSA with parameter `q_v`; temperature
//! schedule `T(t) = T₀ (2^{q_v−1} − 1) / ((1 + t)^{q_v−1} − 1)`; generalised Metropolis acceptance
//! with parameter `q_a`. Deterministic for a given RNG.

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

/// Settings of [`minimise`].
#[derive(Debug, Clone)]
pub struct AnnealOptions {
    pub initial_temperature: f64,
    pub visit: f64,
    pub accept: f64,
    /// Stop after this many cost evaluations.
    pub max_evaluations: usize,
    /// Stop as soon as the cost is at or below this.
    pub target: f64,
    /// Restart the temperature when it falls below `initial_temperature · restart_ratio`.
    pub restart_ratio: f64,
}

impl Default for AnnealOptions {
    fn default() -> Self {
        AnnealOptions {
            initial_temperature: 5230.0,
            visit: 2.62,
            accept: -5.0,
            max_evaluations: 2000,
            target: 0.0,
            restart_ratio: 2e-5,
        }
    }
}

/// Outcome of [`minimise`].
#[derive(Debug, Clone)]
pub struct AnnealResult {
    pub x: Vec<f64>,
    pub cost: f64,
    pub evaluations: usize,
    /// Whether the target cost was reached.
    pub reached_target: bool,
}

/// ln Γ(x) for x > 0 (Lanczos, g = 7, 9 terms; relative error ~1e-15).
fn ln_gamma(x: f64) -> f64 {
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + 7.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// One step of the GSA visiting distribution at `temperature` (per coordinate).
fn visit_step(rng: &mut impl Rng, temperature: f64, qv: f64) -> f64 {
    let pi = std::f64::consts::PI;
    let f1 = (temperature.ln() / (qv - 1.0)).exp();
    let f2 = ((4.0 - qv) * (qv - 1.0).ln()).exp();
    let f3 = ((2.0 - qv) * 2f64.ln() / (qv - 1.0)).exp();
    let f4 = pi.sqrt() * f1 * f2 / (f3 * (3.0 - qv));
    let f5 = 1.0 / (qv - 1.0) - 0.5;
    let f6 = pi * (1.0 - f5) / (pi * (1.0 - f5)).sin() / ln_gamma(2.0 - f5).exp();
    let sigma = (-(qv - 1.0) * (f6 / f4).ln() / (3.0 - qv)).exp();
    let x: f64 = StandardNormal.sample(rng);
    let y: f64 = StandardNormal.sample(rng);
    let den = ((qv - 1.0) * y.abs().max(1e-300).ln() / (3.0 - qv)).exp();
    let step = sigma * x / den;
    step.clamp(-1e8, 1e8)
}

/// Wrap `x` into `[lo, hi]` (periodic, as GSA's visits are).
fn wrap(x: f64, lo: f64, hi: f64) -> f64 {
    let w = hi - lo;
    if !x.is_finite() || w <= 0.0 {
        return lo;
    }
    lo + (x - lo).rem_euclid(w)
}

/// Minimise `cost` over the box `bounds`, starting at `start`.
pub fn minimise(
    mut cost: impl FnMut(&[f64]) -> f64,
    bounds: &[(f64, f64)],
    start: &[f64],
    options: &AnnealOptions,
    rng: &mut impl Rng,
) -> AnnealResult {
    let dim = bounds.len();
    let mut evaluations = 0;
    let mut eval = |x: &[f64], evaluations: &mut usize| {
        *evaluations += 1;
        let c = cost(x);
        if c.is_finite() {
            c
        } else {
            f64::MAX
        }
    };
    let mut current: Vec<f64> = start
        .iter()
        .zip(bounds)
        .map(|(x, b)| x.clamp(b.0, b.1))
        .collect();
    let mut current_cost = eval(&current, &mut evaluations);
    let mut best = current.clone();
    let mut best_cost = current_cost;
    let qv = options.visit;
    let qa = options.accept;
    let t1 = (2f64.powf(qv - 1.0)) - 1.0;
    let mut step = 0usize;
    let done = |c: f64, e: usize| c <= options.target || e >= options.max_evaluations;
    while !done(best_cost, evaluations) {
        step += 1;
        let temperature =
            options.initial_temperature * t1 / ((1.0 + step as f64).powf(qv - 1.0) - 1.0);
        if temperature < options.initial_temperature * options.restart_ratio {
            // reannealing: restart from a random point
            step = 0;
            current = bounds.iter().map(|b| rng.random_range(b.0..=b.1)).collect();
            current_cost = eval(&current, &mut evaluations);
            continue;
        }
        let t_accept = temperature / (step as f64 + 1.0);
        // a full move in all coordinates, then single-coordinate moves (as GSA's Markov chain)
        for k in 0..=dim {
            if done(best_cost, evaluations) {
                break;
            }
            let mut candidate = current.clone();
            if k == 0 {
                for (c, b) in candidate.iter_mut().zip(bounds) {
                    *c = wrap(
                        *c + visit_step(rng, temperature, qv) * (b.1 - b.0) * 0.1,
                        b.0,
                        b.1,
                    );
                }
            } else {
                let b = bounds[k - 1];
                candidate[k - 1] = wrap(
                    candidate[k - 1] + visit_step(rng, temperature, qv) * (b.1 - b.0) * 0.1,
                    b.0,
                    b.1,
                );
            }
            let c = eval(&candidate, &mut evaluations);
            let accept = if c < current_cost {
                true
            } else {
                let factor = 1.0 - (1.0 - qa) * (c - current_cost) / t_accept;
                let p = if factor <= 0.0 {
                    0.0
                } else {
                    (factor.ln() / (1.0 - qa)).exp()
                };
                rng.random::<f64>() < p
            };
            if accept {
                current = candidate;
                current_cost = c;
                if c < best_cost {
                    best = current.clone();
                    best_cost = c;
                    // local pattern search around the new best
                    let (x, cst) = pattern_search(
                        &mut eval,
                        &mut evaluations,
                        bounds,
                        &best,
                        best_cost,
                        options,
                    );
                    best = x;
                    best_cost = cst;
                    current = best.clone();
                    current_cost = best_cost;
                }
            }
        }
    }
    AnnealResult {
        reached_target: best_cost <= options.target,
        x: best,
        cost: best_cost,
        evaluations,
    }
}

/// Compass search: try ± steps on each coordinate, halve the step when none improves.
fn pattern_search(
    eval: &mut impl FnMut(&[f64], &mut usize) -> f64,
    evaluations: &mut usize,
    bounds: &[(f64, f64)],
    start: &[f64],
    start_cost: f64,
    options: &AnnealOptions,
) -> (Vec<f64>, f64) {
    let mut x = start.to_vec();
    let mut cost = start_cost;
    let mut step = 0.1;
    let mut budget = 12 * bounds.len();
    while step > 1e-4
        && budget > 0
        && cost > options.target
        && *evaluations < options.max_evaluations
    {
        let mut improved = false;
        for k in 0..bounds.len() {
            for sign in [1.0, -1.0] {
                let mut y = x.clone();
                y[k] = (y[k] + sign * step * (bounds[k].1 - bounds[k].0))
                    .clamp(bounds[k].0, bounds[k].1);
                let c = eval(&y, evaluations);
                budget = budget.saturating_sub(1);
                if c < cost {
                    x = y;
                    cost = c;
                    improved = true;
                    break;
                }
            }
        }
        if !improved {
            step *= 0.5;
        }
    }
    (x, cost)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn ln_gamma_matches_known_values() {
        for (x, want) in [
            (1.0, 0.0),
            (2.0, 0.0),
            (0.5, std::f64::consts::PI.sqrt().ln()),
            (5.0, 24f64.ln()),
            (1.8827, -0.0445),
        ] {
            assert!(
                (ln_gamma(x) - want).abs() < 1e-3,
                "lnΓ({x}) = {} vs {want}",
                ln_gamma(x)
            );
        }
    }

    #[test]
    fn finds_the_global_minimum_of_rastrigin_3d() {
        // many local minima; global minimum 0 at the origin
        let f = |x: &[f64]| -> f64 {
            10.0 * x.len() as f64
                + x.iter()
                    .map(|v| v * v - 10.0 * (2.0 * std::f64::consts::PI * v).cos())
                    .sum::<f64>()
        };
        let bounds = [(-5.12, 5.12); 3];
        let mut found = 0;
        for seed in 0..10 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let options = AnnealOptions {
                max_evaluations: 6000,
                target: 1e-6,
                ..AnnealOptions::default()
            };
            let r = minimise(f, &bounds, &[4.0, -3.0, 2.5], &options, &mut rng);
            if r.cost < 1e-3 {
                found += 1;
            }
        }
        assert!(found >= 8, "global minimum found in {found}/10 runs");
    }

    #[test]
    fn same_seed_same_result() {
        let f = |x: &[f64]| (x[0] - 0.3).powi(2) + (x[1] + 0.2).abs();
        let run = |seed| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            minimise(
                f,
                &[(-1.0, 1.0); 2],
                &[0.9, 0.9],
                &AnnealOptions {
                    max_evaluations: 300,
                    ..Default::default()
                },
                &mut rng,
            )
            .x
        };
        assert_eq!(run(4), run(4));
    }
}
