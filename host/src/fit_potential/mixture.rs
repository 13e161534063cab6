//! The Gaussian mixture fit: k-means seeding, then expectation maximisation, and the wells
//! of the potential taken from its components.

use super::*;

/// One fitted mixture component.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Component {
    /// Mixture weight (the weights sum to 1).
    pub weight: f64,
    /// Mean.
    pub mean: [f64; 3],
    /// Per-axis variance.
    pub var: [f64; 3],
}

/// The result of [`fit_mixture`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Mixture {
    /// Components, heaviest first.
    pub components: Vec<Component>,
    /// Final log-likelihood of the samples.
    pub log_likelihood: f64,
    /// EM iterations run.
    pub iterations: usize,
    /// Whether the log-likelihood converged (relative change below 1e-10 per sample).
    pub converged: bool,
}

pub(crate) const MAX_EM_ITERATIONS: usize = 1000;
pub(crate) const LLOYD_ITERATIONS: usize = 20;

pub(crate) fn uniform(rng: &mut Pcg64) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

pub(crate) fn mean_var(data: &[[f64; 3]]) -> ([f64; 3], [f64; 3]) {
    let n = data.len().max(1) as f64;
    let mut m = [0.0; 3];
    for p in data {
        for k in 0..3 {
            m[k] += p[k] / n;
        }
    }
    let mut v = [0.0; 3];
    for p in data {
        for k in 0..3 {
            v[k] += (p[k] - m[k]).powi(2) / n;
        }
    }
    (m, v)
}

/// k-means++ seeding and Lloyd refinement on standardised data; returns the centres.
pub(crate) fn kmeans(
    data: &[[f64; 3]],
    k: usize,
    scale: [f64; 3],
    rng: &mut Pcg64,
) -> Vec<[f64; 3]> {
    let dist2 = |a: &[f64; 3], b: &[f64; 3]| -> f64 {
        (0..3).map(|j| ((a[j] - b[j]) / scale[j]).powi(2)).sum()
    };
    let n = data.len();
    let mut centres = vec![data[(rng.next_u64() % n as u64) as usize]];
    let mut d2: Vec<f64> = data.iter().map(|p| dist2(p, &centres[0])).collect();
    while centres.len() < k {
        let total: f64 = d2.iter().sum();
        let idx = if total > 0.0 {
            let target = uniform(rng) * total;
            let mut acc = 0.0;
            let mut chosen = n - 1;
            for (i, &w) in d2.iter().enumerate() {
                acc += w;
                if acc > target {
                    chosen = i;
                    break;
                }
            }
            chosen
        } else {
            (rng.next_u64() % n as u64) as usize
        };
        let c = data[idx];
        for (p, d) in data.iter().zip(d2.iter_mut()) {
            *d = d.min(dist2(p, &c));
        }
        centres.push(c);
    }
    let mut assign = vec![0usize; n];
    for _ in 0..LLOYD_ITERATIONS {
        let mut changed = false;
        for (p, a) in data.iter().zip(assign.iter_mut()) {
            let best = (0..k)
                .min_by(|&i, &j| dist2(p, &centres[i]).total_cmp(&dist2(p, &centres[j])))
                .unwrap_or(0);
            changed |= best != *a;
            *a = best;
        }
        let mut sums = vec![[0.0f64; 3]; k];
        let mut counts = vec![0usize; k];
        for (p, &a) in data.iter().zip(&assign) {
            for j in 0..3 {
                sums[a][j] += p[j];
            }
            counts[a] += 1;
        }
        for c in 0..k {
            if counts[c] > 0 {
                for j in 0..3 {
                    centres[c][j] = sums[c][j] / counts[c] as f64;
                }
            }
        }
        if !changed {
            break;
        }
    }
    centres
}

/// Fits a `k`-component Gaussian mixture with diagonal covariances to `data` by EM from a
/// k-means++ start. Deterministic for a seed. Needs `data.len() >= k >= 1`.
pub fn fit_mixture(data: &[[f64; 3]], k: usize, seed: u64) -> Mixture {
    let n = data.len();
    if n == 0 || k == 0 {
        return Mixture {
            components: Vec::new(),
            log_likelihood: 0.0,
            iterations: 0,
            converged: false,
        };
    }
    let k = k.min(n);
    let mut rng = Pcg64::seed_from_u64(seed);
    let (_, global_var) = mean_var(data);
    let scale = global_var.map(|v| if v > 0.0 { v.sqrt() } else { 1.0 });
    // Variance floor: the firmware's smallest width, or a millionth of the data's variance.
    let floor = global_var.map(|v| (f64::from(MIN_WIDTH).powi(2)).max(1e-6 * v));
    let centres = kmeans(data, k, scale, &mut rng);
    let mut comps: Vec<Component> = centres
        .iter()
        .map(|&c| Component {
            weight: 1.0 / k as f64,
            mean: c,
            var: [0.0; 3],
        })
        .collect();
    // Initial variances and weights from the hard k-means assignment.
    {
        let dist2 = |a: &[f64; 3], b: &[f64; 3]| -> f64 {
            (0..3).map(|j| ((a[j] - b[j]) / scale[j]).powi(2)).sum()
        };
        let mut counts = vec![0usize; k];
        let mut sq = vec![[0.0f64; 3]; k];
        for p in data {
            let c = (0..k)
                .min_by(|&i, &j| dist2(p, &centres[i]).total_cmp(&dist2(p, &centres[j])))
                .unwrap_or(0);
            counts[c] += 1;
            for j in 0..3 {
                sq[c][j] += (p[j] - centres[c][j]).powi(2);
            }
        }
        for (c, comp) in comps.iter_mut().enumerate() {
            comp.weight = (counts[c].max(1)) as f64 / (n + k) as f64;
            for j in 0..3 {
                comp.var[j] = if counts[c] > 1 {
                    (sq[c][j] / counts[c] as f64).max(floor[j])
                } else {
                    global_var[j].max(floor[j])
                };
            }
        }
    }
    let mut resp = vec![0.0f64; n * k];
    let mut log_likelihood = f64::NEG_INFINITY;
    let mut iterations = 0;
    let mut converged = false;
    let ln_2pi = (2.0 * std::f64::consts::PI).ln();
    while iterations < MAX_EM_ITERATIONS {
        iterations += 1;
        // E step (log-sum-exp).
        let consts: Vec<f64> = comps
            .iter()
            .map(|c| c.weight.ln() - 0.5 * (0..3).map(|j| ln_2pi + c.var[j].ln()).sum::<f64>())
            .collect();
        let mut ll = 0.0;
        for (p, r) in data.iter().zip(resp.chunks_exact_mut(k)) {
            let mut max = f64::NEG_INFINITY;
            for (c, (comp, rc)) in comps.iter().zip(r.iter_mut()).enumerate() {
                let q: f64 = (0..3)
                    .map(|j| (p[j] - comp.mean[j]).powi(2) / comp.var[j])
                    .sum();
                *rc = consts[c] - 0.5 * q;
                max = max.max(*rc);
            }
            let mut sum = 0.0;
            for rc in r.iter_mut() {
                *rc = (*rc - max).exp();
                sum += *rc;
            }
            for rc in r.iter_mut() {
                *rc /= sum;
            }
            ll += max + sum.ln();
        }
        // M step.
        for (c, comp) in comps.iter_mut().enumerate() {
            let nk: f64 = resp.chunks_exact(k).map(|r| r[c]).sum();
            if nk < 1e-9 {
                // A component that lost every sample keeps its place and width.
                comp.weight = 0.0;
                continue;
            }
            let mut mean = [0.0; 3];
            for (p, r) in data.iter().zip(resp.chunks_exact(k)) {
                for j in 0..3 {
                    mean[j] += r[c] * p[j];
                }
            }
            mean.iter_mut().for_each(|m| *m /= nk);
            let mut var = [0.0; 3];
            for (p, r) in data.iter().zip(resp.chunks_exact(k)) {
                for j in 0..3 {
                    var[j] += r[c] * (p[j] - mean[j]).powi(2);
                }
            }
            for j in 0..3 {
                var[j] = (var[j] / nk).max(floor[j]);
            }
            *comp = Component {
                weight: nk / n as f64,
                mean,
                var,
            };
        }
        // Keep weights positive for the logarithm (an emptied component gets a tiny weight).
        for comp in comps.iter_mut() {
            comp.weight = comp.weight.max(1e-12);
        }
        let change = ll - log_likelihood;
        log_likelihood = ll;
        if change.abs() <= 1e-10 * n as f64 {
            converged = true;
            break;
        }
    }
    comps.sort_by(|a, b| {
        b.weight
            .total_cmp(&a.weight)
            .then(a.mean[0].total_cmp(&b.mean[0]))
            .then(a.mean[1].total_cmp(&b.mean[1]))
    });
    Mixture {
        components: comps,
        log_likelihood,
        iterations,
        converged,
    }
}

/// The wells of a mixture: heaviest first, depth relative to the heaviest, width = standard
/// deviation (clamped to the firmware's range).
pub fn wells_of(mixture: &Mixture) -> Vec<Well> {
    let max_w = mixture
        .components
        .iter()
        .map(|c| c.weight)
        .fold(0.0f64, f64::max)
        .max(f64::MIN_POSITIVE);
    mixture
        .components
        .iter()
        .map(|c| Well {
            center: c.mean.map(|m| m as f32),
            depth: ((c.weight / max_w) as f32).max(MIN_DEPTH),
            width: c.var.map(|v| (v.sqrt() as f32).clamp(MIN_WIDTH, MAX_WIDTH)),
        })
        .collect()
}
