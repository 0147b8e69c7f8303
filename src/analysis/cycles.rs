//! Cyclic loading measurements (spec Section 7; paper Figs. 19, 20).
//!
//! The servo target is `S(t) = mean + amp * cos(2 pi (t - t_start) / T)`, so each cycle
//! starts and ends at the stress maximum and has its minimum half-way. The residual
//! strain of a cycle is the strain at its stress minimum; its growth from cycle to
//! cycle is the ratcheting the paper reports. Cycles are cut by the known period
//! rather than found from the signal, so noise cannot split or merge cycles.

/// One sample of the recorded cyclic test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Simulation time, s.
    pub time: f64,
    /// Axial strain (compression positive).
    pub strain: f64,
    /// Axial stress, Pa (compression positive).
    pub stress: f64,
}

/// Measurements of one complete loading cycle.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Cycle {
    /// 1-based cycle number `k`; the cycle spans `[t_start + (k-1) T, t_start + k T)`.
    pub index: usize,
    /// Start of the cycle, s (a stress maximum of the target).
    pub t_begin: f64,
    /// End of the cycle, s (exclusive).
    pub t_end: f64,
    /// Smallest sampled stress in the cycle, Pa.
    pub min_stress: f64,
    /// Largest sampled stress in the cycle, Pa.
    pub max_stress: f64,
    /// Strain at the stress minimum (first sample attaining it): the residual strain.
    pub residual_strain: f64,
    /// Residual strain minus the previous cycle's residual strain. For the first
    /// detected cycle (or one whose predecessor was not detected) there is no previous
    /// minimum, so it is measured from the strain of the cycle's first sample (at
    /// `t_begin`, the target maximum, to within one sampling interval); that value
    /// includes the elastic recovery of the first unloading and is not comparable with
    /// the later increments.
    pub residual_strain_increment: f64,
    /// Least-squares slope of stress vs strain on the loading branch (minimum to end of
    /// cycle), over the points between 20 % and 80 % of the branch's stress range, Pa.
    /// `None` if fewer than two such points or no strain spread.
    pub loading_modulus: Option<f64>,
    /// As `loading_modulus`, on the unloading branch (start of cycle to the minimum).
    pub unloading_modulus: Option<f64>,
}

/// Lower end of the branch window used for the cycle moduli, as a fraction of the
/// branch's stress range: excludes the rounded turning point at the minimum.
pub const BRANCH_LO: f64 = 0.2;
/// Upper end of the branch window: excludes the turning point at the maximum, where
/// plastic strain accumulates.
pub const BRANCH_HI: f64 = 0.8;

/// Least-squares slope of y on x; `None` for fewer than two points or no x spread.
fn slope(xy: &[(f64, f64)]) -> Option<f64> {
    if xy.len() < 2 {
        return None;
    }
    let n = xy.len() as f64;
    let mx = xy.iter().map(|p| p.0).sum::<f64>() / n;
    let my = xy.iter().map(|p| p.1).sum::<f64>() / n;
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for &(x, y) in xy {
        sxx += (x - mx) * (x - mx);
        sxy += (x - mx) * (y - my);
    }
    let s = sxy / sxx;
    (sxx > 0.0 && s.is_finite()).then_some(s)
}

/// Modulus of one branch: slope over the samples whose stress lies between
/// [`BRANCH_LO`] and [`BRANCH_HI`] of the way from the branch's minimum to its maximum.
fn branch_modulus(branch: &[Sample]) -> Option<f64> {
    let lo = branch
        .iter()
        .map(|s| s.stress)
        .fold(f64::INFINITY, f64::min);
    let hi = branch
        .iter()
        .map(|s| s.stress)
        .fold(f64::NEG_INFINITY, f64::max);
    let range = hi - lo;
    if range <= 0.0 {
        return None;
    }
    let (a, b) = (lo + BRANCH_LO * range, lo + BRANCH_HI * range);
    let xy: Vec<(f64, f64)> = branch
        .iter()
        .filter(|s| a <= s.stress && s.stress <= b)
        .map(|s| (s.strain, s.stress))
        .collect();
    slope(&xy)
}

/// Median of the positive time steps: the sampling interval used to decide whether a
/// cycle is completely sampled.
fn median_step(samples: &[Sample]) -> Option<f64> {
    let mut steps: Vec<f64> = samples
        .windows(2)
        .map(|w| w[1].time - w[0].time)
        .filter(|&d| d > 0.0)
        .collect();
    if steps.is_empty() {
        return None;
    }
    steps.sort_by(f64::total_cmp);
    Some(steps[steps.len() / 2])
}

/// Splits a time-ordered record into the cycles of period `period` starting at
/// `t_start` and measures each complete one. Samples before `t_start` are ignored. A
/// cycle is complete when its first sample lies within 1.01 sampling intervals (the
/// median time step) of `t_begin` and its last within 1.01 intervals of `t_end`; other
/// cycles (in particular the trailing partial one) are dropped. Times within 1e-9
/// periods of a cycle boundary are snapped to it, so a sample at `t_start + k T`
/// belongs to cycle `k + 1` despite rounding. Returns an empty list for invalid input
/// (non-positive or non-finite period, non-finite values, times not non-decreasing).
pub fn detect_cycles(samples: &[Sample], period: f64, t_start: f64) -> Vec<Cycle> {
    let valid = period.is_finite()
        && period > 0.0
        && t_start.is_finite()
        && samples
            .iter()
            .all(|s| s.time.is_finite() && s.strain.is_finite() && s.stress.is_finite())
        && samples.windows(2).all(|w| w[0].time <= w[1].time);
    if !valid {
        return Vec::new();
    }
    let Some(dt) = median_step(samples) else {
        return Vec::new();
    };
    let cycle_of = |t: f64| -> Option<usize> {
        let mut x = (t - t_start) / period;
        if (x - x.round()).abs() < 1e-9 {
            x = x.round();
        }
        (x >= 0.0).then(|| x.floor() as usize + 1)
    };

    let mut cycles: Vec<Cycle> = Vec::new();
    let mut i = 0;
    while i < samples.len() {
        let Some(k) = cycle_of(samples[i].time) else {
            i += 1;
            continue;
        };
        let mut j = i + 1;
        while j < samples.len() && cycle_of(samples[j].time) == Some(k) {
            j += 1;
        }
        let group = &samples[i..j];
        i = j;

        let t_begin = t_start + (k - 1) as f64 * period;
        let t_end = t_start + k as f64 * period;
        let tol = 1.01 * dt;
        let complete = group.len() >= 3
            && group[0].time <= t_begin + tol
            && group[group.len() - 1].time >= t_end - tol;
        if !complete {
            continue;
        }
        let mut imin = 0;
        let mut imax = 0;
        for (n, s) in group.iter().enumerate() {
            if s.stress < group[imin].stress {
                imin = n;
            }
            if s.stress > group[imax].stress {
                imax = n;
            }
        }
        let residual_strain = group[imin].strain;
        let reference = match cycles.last() {
            Some(prev) if prev.index + 1 == k => prev.residual_strain,
            _ => group[0].strain,
        };
        cycles.push(Cycle {
            index: k,
            t_begin,
            t_end,
            min_stress: group[imin].stress,
            max_stress: group[imax].stress,
            residual_strain,
            residual_strain_increment: residual_strain - reference,
            loading_modulus: branch_modulus(&group[imin..]),
            unloading_modulus: branch_modulus(&group[..=imin]),
        });
    }
    cycles
}

/// Indices of local minima of `values`, for signals whose period is not known: index
/// `i` is reported when `values[i]` is strictly smaller than every value up to
/// `min_separation` places before it and no larger than every value up to
/// `min_separation` places after it (windows clipped at the ends; a flat bottom is
/// reported at its first index). Any two reported indices are therefore more than
/// `min_separation` apart (0 is treated as 1). The end points are never reported, since
/// a record cut mid-descent would otherwise show a false minimum. NaN values are never
/// minima and never disqualify a neighbour.
pub fn local_minima(values: &[f64], min_separation: usize) -> Vec<usize> {
    let sep = min_separation.max(1);
    let n = values.len();
    if n < 3 {
        return Vec::new();
    }
    (1..n - 1)
        .filter(|&i| {
            let v = values[i];
            if v.is_nan() {
                return false;
            }
            let lo = i.saturating_sub(sep);
            let hi = (i + sep).min(n - 1);
            let left = values[lo..i].iter().all(|&w| w > v || w.is_nan());
            let right = values[i + 1..=hi].iter().all(|&w| w >= v || w.is_nan());
            left && right
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    const T: f64 = 1.0;
    const T0: f64 = 2.0;
    const STEPS: usize = 200;
    const SMAX: f64 = 7.0e6;
    const SMIN: f64 = 3.5e6;
    const E_CYC: f64 = 400e6;
    const EPS0: f64 = 0.138;

    /// Plastic increment of cycle `k` (1-based).
    fn inc(k: usize) -> f64 {
        1e-3 * 0.8f64.powi(k as i32)
    }

    /// Plastic strain accumulated by the end of cycle `k`.
    fn plastic(k: usize) -> f64 {
        (1..=k).map(inc).sum()
    }

    /// A monotone ramp to `SMAX` before `T0`, then `cycles` cosine cycles; strain =
    /// elastic + plastic, the plastic increment of each cycle applied smoothly during
    /// the first 5 % of it (stress above 97.5 % of the range, outside the moduli
    /// window). `noise` is a relative stress perturbation.
    fn signal(cycles: f64, noise: f64) -> Vec<Sample> {
        let mean = 0.5 * (SMAX + SMIN);
        let amp = 0.5 * (SMAX - SMIN);
        let mut out: Vec<Sample> = (0..100)
            .map(|i| {
                let f = i as f64 / 100.0;
                Sample {
                    time: f * T0,
                    strain: f * EPS0,
                    stress: f * SMAX,
                }
            })
            .collect();
        let n = (cycles * STEPS as f64) as usize;
        for i in 0..n {
            let k = i / STEPS + 1;
            let frac = (i % STEPS) as f64 / STEPS as f64;
            let u = (frac / 0.05).min(1.0);
            let p = plastic(k - 1) + inc(k) * u * u * (3.0 - 2.0 * u);
            let target = mean + amp * (TAU * i as f64 / STEPS as f64).cos();
            out.push(Sample {
                time: T0 + i as f64 * T / STEPS as f64,
                strain: EPS0 + (target - SMAX) / E_CYC + p,
                stress: target + noise * amp * (i as f64 * 2.3).sin(),
            });
        }
        out
    }

    #[test]
    fn ten_cycles_exact() {
        let s = signal(10.4, 0.0);
        let c = detect_cycles(&s, T, T0);
        assert_eq!(c.len(), 10);
        for (n, cy) in c.iter().enumerate() {
            let k = n + 1;
            assert_eq!(cy.index, k);
            assert!((cy.t_begin - (T0 + (k - 1) as f64 * T)).abs() < 1e-12);
            assert!((cy.t_end - (T0 + k as f64 * T)).abs() < 1e-12);
            assert!((cy.min_stress - SMIN).abs() < 1e-6);
            assert!((cy.max_stress - SMAX).abs() < 1e-6);
            let r = EPS0 + (SMIN - SMAX) / E_CYC + plastic(k);
            assert!((cy.residual_strain - r).abs() < 1e-9, "{k}");
            let expected_inc = if k == 1 { r - EPS0 } else { inc(k) };
            assert!(
                (cy.residual_strain_increment - expected_inc).abs() < 1e-9,
                "{k}"
            );
            let lm = cy.loading_modulus.unwrap();
            let um = cy.unloading_modulus.unwrap();
            assert!(((lm - E_CYC) / E_CYC).abs() < 1e-6, "{k} {lm}");
            assert!(((um - E_CYC) / E_CYC).abs() < 1e-6, "{k} {um}");
        }
    }

    #[test]
    fn partial_final_cycle_dropped_and_exact_end_kept() {
        assert_eq!(detect_cycles(&signal(9.5, 0.0), T, T0).len(), 9);
        assert_eq!(detect_cycles(&signal(9.98, 0.0), T, T0).len(), 9);
        // Record ending one sample before t_end still counts the cycle as complete.
        assert_eq!(detect_cycles(&signal(10.0, 0.0), T, T0).len(), 10);
    }

    #[test]
    fn noise_robustness() {
        let s = signal(10.4, 0.002);
        let c = detect_cycles(&s, T, T0);
        assert_eq!(c.len(), 10);
        for (n, cy) in c.iter().enumerate() {
            let k = n + 1;
            let r = EPS0 + (SMIN - SMAX) / E_CYC + plastic(k);
            assert!((cy.residual_strain - r).abs() < 2e-5, "{k}");
            if k > 1 {
                assert!((cy.residual_strain_increment - inc(k)).abs() < 4e-5, "{k}");
            }
            let lm = cy.loading_modulus.unwrap();
            let um = cy.unloading_modulus.unwrap();
            assert!(((lm - E_CYC) / E_CYC).abs() < 0.01, "{k} {lm}");
            assert!(((um - E_CYC) / E_CYC).abs() < 0.01, "{k} {um}");
        }
    }

    #[test]
    fn invalid_input_gives_no_cycles() {
        let s = signal(3.0, 0.0);
        assert!(detect_cycles(&s, 0.0, T0).is_empty());
        assert!(detect_cycles(&s, f64::NAN, T0).is_empty());
        assert!(detect_cycles(&[], T, T0).is_empty());
        let mut bad = s.clone();
        bad.swap(150, 151);
        assert!(detect_cycles(&bad, T, T0).is_empty());
        bad = s.clone();
        bad[150].stress = f64::NAN;
        assert!(detect_cycles(&bad, T, T0).is_empty());
        // Record starting late: cycle 1 is partial and dropped, cycle 2 measured from
        // its own first sample.
        let late: Vec<Sample> = s.iter().copied().filter(|x| x.time > T0 + 0.3).collect();
        let c = detect_cycles(&late, T, T0);
        assert_eq!(c.iter().map(|c| c.index).collect::<Vec<_>>(), vec![2, 3]);
        let r2 = EPS0 + (SMIN - SMAX) / E_CYC + plastic(2);
        let start2 = EPS0 + plastic(1);
        assert!((c[0].residual_strain_increment - (r2 - start2)).abs() < 1e-9);
    }

    #[test]
    fn local_minima_cases() {
        let v: Vec<f64> = (0..100).map(|i| (i as f64 * TAU / 20.0).cos()).collect();
        assert_eq!(local_minima(&v, 5), vec![10, 30, 50, 70, 90]);
        // Flat bottom reported once, at its first index.
        assert_eq!(local_minima(&[3.0, 1.0, 1.0, 1.0, 2.0], 1), vec![1]);
        // Separation: two dips 2 apart with separation 3 -> only the deeper one.
        assert_eq!(local_minima(&[5.0, 1.0, 4.0, 0.5, 5.0, 6.0], 3), vec![3]);
        assert_eq!(local_minima(&[5.0, 1.0, 4.0, 0.5, 5.0, 6.0], 1), vec![1, 3]);
        // End points and constants are not minima; NaN is ignored.
        assert!(local_minima(&[1.0, 2.0, 3.0], 1).is_empty());
        assert!(local_minima(&[2.0, 2.0, 2.0, 2.0], 1).is_empty());
        assert_eq!(local_minima(&[3.0, f64::NAN, 1.0, 2.0], 1), vec![2]);
        assert!(local_minima(&[], 0).is_empty());
        assert_eq!(local_minima(&[2.0, 1.0, 2.0], 0), vec![1]);
    }
}
