//! Stress-strain curve measurements for uniaxial compression (spec Section 7).
//!
//! Conventions: compressive stress and strain are positive; a curve is a sequence of
//! samples in loading order. Every measurement returns `None` instead of a number when
//! the curve cannot support it (empty, too short, non-finite values, degenerate fit),
//! so a report never shows a value that was not actually measured.

/// One sample of a stress-strain curve; the unit of every function in this module.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvePoint {
    /// Axial strain (dimensionless, compression positive).
    pub strain: f64,
    /// Axial stress in Pa (compression positive).
    pub stress: f64,
}

/// The linear stage fitted by least squares, kept whole so that the derived
/// measurements (yield, end of linearity) use the same line that E was reported from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ElasticFit {
    /// Slope of the fitted line, Pa: the elastic modulus E.
    pub modulus: f64,
    /// Stress of the fitted line at zero strain, Pa; absorbs locked-in stress.
    pub intercept: f64,
    /// Lower stress bound of the fitting window, Pa (`lo` times the first-peak stress).
    pub window_lo: f64,
    /// Upper stress bound of the fitting window, Pa (`hi` times the first-peak stress).
    pub window_hi: f64,
    /// Number of curve points in the fit, to judge how well the window was sampled.
    pub points: usize,
    /// Coefficient of determination of the fit; 1 when the fitted points are collinear.
    pub r_squared: f64,
}

impl ElasticFit {
    /// Stress on the fitted elastic line at `strain`, Pa.
    pub fn stress_at(&self, strain: f64) -> f64 {
        self.modulus * strain + self.intercept
    }
}

/// A yield strength together with the name of the rule that produced it, because the
/// spec requires yield strengths to be reported with their rule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YieldPoint {
    /// Yield strength, Pa.
    pub strength: f64,
    /// Strain at which the rule places the yield point.
    pub strain: f64,
    /// Name of the rule, e.g. `"tangent-intersection"` or `"offset"`.
    pub rule: &'static str,
}

/// Relative drop below the running maximum that ends the search for the first peak:
/// large enough to ignore DEM plateau fluctuations, small enough to catch a real
/// post-peak softening.
pub const FIRST_PEAK_DROP: f64 = 0.05;

/// Fraction of the global maximum the running maximum must reach before a drop can end
/// the first-peak search, so that start-up jitter near zero stress (where a 5 % drop is
/// a tiny absolute change) is not taken for a peak.
pub const FIRST_PEAK_FLOOR: f64 = 0.1;

/// Relative departure from the elastic line at which [`plateau_window_after_peak`]
/// considers the curve to have left the linear stage.
pub const PLATEAU_DEPARTURE: f64 = 0.05;

/// Strain width of the automatic plateau window of [`plateau_window_after_peak`].
pub const PLATEAU_WIDTH: f64 = 0.05;

/// Least-squares line through a set of points.
struct Line {
    slope: f64,
    intercept: f64,
    points: usize,
    r_squared: f64,
}

/// Least-squares line y = slope * x + intercept (centred two-pass sums for accuracy);
/// `None` for fewer than two points or no spread in x.
fn fit_line(xy: &[(f64, f64)]) -> Option<Line> {
    if xy.len() < 2 {
        return None;
    }
    let n = xy.len() as f64;
    let mx = xy.iter().map(|p| p.0).sum::<f64>() / n;
    let my = xy.iter().map(|p| p.1).sum::<f64>() / n;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for &(x, y) in xy {
        let (dx, dy) = (x - mx, y - my);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    if sxx <= 0.0 {
        return None;
    }
    let slope = sxy / sxx;
    let intercept = my - slope * mx;
    let ss_res: f64 = xy
        .iter()
        .map(|&(x, y)| (y - (slope * x + intercept)).powi(2))
        .sum();
    let r_squared = if syy > 0.0 { 1.0 - ss_res / syy } else { 1.0 };
    if !(slope.is_finite() && intercept.is_finite()) {
        return None;
    }
    Some(Line {
        slope,
        intercept,
        points: xy.len(),
        r_squared,
    })
}

/// True for a non-empty curve of finite numbers; every public measurement requires it.
fn usable(curve: &[CurvePoint]) -> bool {
    !curve.is_empty()
        && curve
            .iter()
            .all(|p| p.strain.is_finite() && p.stress.is_finite())
}

/// Index of the first peak and whether it was ended by a drop (a true local peak)
/// rather than being the global maximum by default (a flat or rising plateau, whose
/// maximum is wherever the test stopped).
pub fn first_peak_index(curve: &[CurvePoint]) -> Option<(usize, bool)> {
    if !usable(curve) {
        return None;
    }
    let global = curve
        .iter()
        .map(|p| p.stress)
        .fold(f64::NEG_INFINITY, f64::max);
    let floor = FIRST_PEAK_FLOOR * global;
    let mut best = 0;
    for (i, p) in curve.iter().enumerate() {
        let max = curve[best].stress;
        if p.stress > max {
            best = i;
        } else if max >= floor && max - p.stress > FIRST_PEAK_DROP * max.abs() {
            return Some((best, true));
        }
    }
    Some((best, false))
}

/// The first peak: the maximum of the curve up to the first point whose stress falls
/// more than [`FIRST_PEAK_DROP`] below the running maximum, or the global maximum
/// (first occurrence) if that never happens. Drops are only considered once the running
/// maximum has reached [`FIRST_PEAK_FLOOR`] times the global maximum. This is the peak the elastic window is
/// relative to, so that a softening drop followed by hardening does not move the window.
pub fn first_peak(curve: &[CurvePoint]) -> Option<CurvePoint> {
    first_peak_index(curve).map(|(i, _)| curve[i])
}

/// The global stress maximum (first occurrence), the reported peak strength.
pub fn peak(curve: &[CurvePoint]) -> Option<CurvePoint> {
    if !usable(curve) {
        return None;
    }
    let mut best = curve[0];
    for p in &curve[1..] {
        if p.stress > best.stress {
            best = *p;
        }
    }
    Some(best)
}

/// Elastic modulus by least squares over the points, at or before the first peak
/// (see [`first_peak`]), whose stress lies in `[lo * peak, hi * peak]`; callers use
/// `lo = 0.1, hi = 0.5`. The window is relative to the peak stress itself, so a curve
/// that starts at a locked-in stress simply contributes fewer low points and the
/// offset ends up in the intercept. `None` if `0 <= lo < hi` fails, the first peak is
/// not positive, or fewer than two points with distinct strains fall in the window.
pub fn elastic_modulus(curve: &[CurvePoint], lo: f64, hi: f64) -> Option<ElasticFit> {
    if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo < hi) {
        return None;
    }
    let (ipk, _) = first_peak_index(curve)?;
    elastic_modulus_relative_to(curve, curve[ipk].stress, lo, hi)
}

/// [`elastic_modulus`] over the stresses `[lo * reference, hi * reference]` of the points
/// at or before the first peak, for a reference stress other than the peak's (the yield
/// strength of a curve whose plateau rises). `None` as for [`elastic_modulus`], or if the
/// reference is not positive.
pub fn elastic_modulus_relative_to(
    curve: &[CurvePoint],
    reference: f64,
    lo: f64,
    hi: f64,
) -> Option<ElasticFit> {
    if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo < hi) {
        return None;
    }
    let (ipk, _) = first_peak_index(curve)?;
    if !(reference > 0.0 && reference.is_finite()) {
        return None;
    }
    let (window_lo, window_hi) = (lo * reference, hi * reference);
    let xy: Vec<(f64, f64)> = curve[..=ipk]
        .iter()
        .filter(|p| window_lo <= p.stress && p.stress <= window_hi)
        .map(|p| (p.strain, p.stress))
        .collect();
    let line = fit_line(&xy)?;
    Some(ElasticFit {
        modulus: line.slope,
        intercept: line.intercept,
        window_lo,
        window_hi,
        points: line.points,
        r_squared: line.r_squared,
    })
}

/// Index of the first point past the elastic window (the first point whose stress
/// exceeds `fit.window_hi`, and any point after it) that is off the elastic line by
/// more than `tolerance` times the line value.
fn departure_index(curve: &[CurvePoint], fit: &ElasticFit, tolerance: f64) -> Option<usize> {
    let start = curve.iter().position(|p| p.stress > fit.window_hi)?;
    (start..curve.len()).find(|&i| {
        let p = curve[i];
        let line = fit.stress_at(p.strain);
        (p.stress - line).abs() > tolerance * line.abs()
    })
}

/// End of linearity: the first point after the elastic window (from the first point
/// whose stress exceeds `fit.window_hi` onward) where `|stress - line| > tolerance *
/// |line|`, e.g. `tolerance = 0.02`. `None` if the curve never leaves the line.
pub fn end_of_linearity(
    curve: &[CurvePoint],
    fit: &ElasticFit,
    tolerance: f64,
) -> Option<CurvePoint> {
    if !(usable(curve) && tolerance.is_finite() && tolerance >= 0.0) {
        return None;
    }
    departure_index(curve, fit, tolerance).map(|i| curve[i])
}

/// Automatic strain window `(lo, hi)` for the plateau tangent. Rule: `lo` is the strain
/// where the curve first departs from the elastic line by more than
/// [`PLATEAU_DEPARTURE`] (see [`end_of_linearity`]); if the first peak is a true local
/// peak (followed by a drop of [`FIRST_PEAK_DROP`]) and lies at a later strain, `lo` is
/// the peak strain instead, so the window starts after a rounded knee. A first peak that
/// is only the global maximum (flat or rising plateau) is not used, since it can sit
/// anywhere on the plateau or at the end of the curve; it is the fallback only when the
/// curve never departs from the line. `hi = lo + PLATEAU_WIDTH`, clipped to the largest
/// strain of the curve. `None` for an unusable curve.
pub fn plateau_window_after_peak(curve: &[CurvePoint], fit: &ElasticFit) -> Option<(f64, f64)> {
    let (ipk, by_drop) = first_peak_index(curve)?;
    let peak_strain = curve[ipk].strain;
    let lo = match departure_index(curve, fit, PLATEAU_DEPARTURE) {
        Some(i) if by_drop => curve[i].strain.max(peak_strain),
        Some(i) => curve[i].strain,
        None => peak_strain,
    };
    let max_strain = curve
        .iter()
        .map(|p| p.strain)
        .fold(f64::NEG_INFINITY, f64::max);
    let lo = lo.min(max_strain);
    Some((lo, (lo + PLATEAU_WIDTH).min(max_strain)))
}

/// Yield strength by the intersection of the elastic line with the plateau tangent
/// (least-squares line over the points with strain in `[plateau_lo_strain,
/// plateau_hi_strain]`); the strength is the elastic-line stress at the intersection.
/// Rule name `"tangent-intersection"`. `None` if the window holds fewer than two
/// points with distinct strains or the two lines are parallel.
pub fn yield_by_tangent_intersection(
    curve: &[CurvePoint],
    fit: &ElasticFit,
    plateau_lo_strain: f64,
    plateau_hi_strain: f64,
) -> Option<YieldPoint> {
    if !usable(curve) || plateau_lo_strain > plateau_hi_strain {
        return None;
    }
    let xy: Vec<(f64, f64)> = curve
        .iter()
        .filter(|p| plateau_lo_strain <= p.strain && p.strain <= plateau_hi_strain)
        .map(|p| (p.strain, p.stress))
        .collect();
    let plateau = fit_line(&xy)?;
    let denom = fit.modulus - plateau.slope;
    if denom.abs() <= 1e-12 * fit.modulus.abs().max(plateau.slope.abs()) {
        return None;
    }
    let strain = (plateau.intercept - fit.intercept) / denom;
    let strength = fit.stress_at(strain);
    (strain.is_finite() && strength.is_finite()).then_some(YieldPoint {
        strength,
        strain,
        rule: "tangent-intersection",
    })
}

/// Yield strength by the offset rule (0.2 %-offset style with `offset_strain = 0.002`):
/// the first point where the curve, having been above the elastic line shifted right by
/// `offset_strain`, falls to or below it; the crossing is interpolated linearly between
/// the bracketing samples. Rule name `"offset"`. `None` if the curve never crosses.
pub fn yield_by_offset(
    curve: &[CurvePoint],
    fit: &ElasticFit,
    offset_strain: f64,
) -> Option<YieldPoint> {
    if !usable(curve) || !offset_strain.is_finite() {
        return None;
    }
    let gap = |p: &CurvePoint| p.stress - fit.stress_at(p.strain - offset_strain);
    let first_above = curve.iter().position(|p| gap(p) > 0.0)?;
    let i = (first_above + 1..curve.len()).find(|&i| gap(&curve[i]) <= 0.0)?;
    let (a, b) = (curve[i - 1], curve[i]);
    let (ga, gb) = (gap(&a), gap(&b));
    let t = ga / (ga - gb);
    Some(YieldPoint {
        strength: a.stress + t * (b.stress - a.stress),
        strain: a.strain + t * (b.strain - a.strain),
        rule: "offset",
    })
}

/// Stress at `strain` by linear interpolation on the first segment, in sample order,
/// whose strain range contains `strain`. For a curve sorted by strain this is ordinary
/// interpolation; for a non-monotone strain history (unloading) it is the first
/// crossing. A zero-length segment gives its first point's stress. `None` outside the
/// curve's range or for an unusable curve.
pub fn interpolate(curve: &[CurvePoint], strain: f64) -> Option<f64> {
    if !usable(curve) || !strain.is_finite() {
        return None;
    }
    if curve.len() == 1 {
        return (curve[0].strain == strain).then_some(curve[0].stress);
    }
    curve.windows(2).find_map(|w| {
        let (a, b) = (w[0], w[1]);
        let inside = (a.strain <= strain && strain <= b.strain)
            || (b.strain <= strain && strain <= a.strain);
        if !inside {
            None
        } else if a.strain == b.strain {
            Some(a.stress)
        } else {
            let t = (strain - a.strain) / (b.strain - a.strain);
            Some(a.stress + t * (b.stress - a.stress))
        }
    })
}

/// [`rms_difference`] over the strain range both curves cover, Pa (how far a run is from a
/// target or reference curve).
pub fn rms_over_common_range(a: &[CurvePoint], b: &[CurvePoint], samples: usize) -> Option<f64> {
    let range = |c: &[CurvePoint]| {
        c.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p.strain), hi.max(p.strain))
            })
    };
    let (a0, a1) = range(a);
    let (b0, b1) = range(b);
    rms_difference(a, b, a0.max(b0), a1.min(b1), samples)
}

/// RMS stress difference between two curves, both interpolated (see [`interpolate`])
/// onto `samples` evenly spaced strains from `strain_lo` to `strain_hi` inclusive (one
/// sample: the midpoint); used to state how close two runs are. `None` if either curve
/// does not cover the range, `samples == 0`, or `strain_lo > strain_hi`.
pub fn rms_difference(
    a: &[CurvePoint],
    b: &[CurvePoint],
    strain_lo: f64,
    strain_hi: f64,
    samples: usize,
) -> Option<f64> {
    if samples == 0 || !(strain_lo.is_finite() && strain_hi.is_finite()) || strain_lo > strain_hi {
        return None;
    }
    let mut sum = 0.0;
    for k in 0..samples {
        let strain = if samples == 1 {
            0.5 * (strain_lo + strain_hi)
        } else {
            // clamped: lo + (hi - lo) can round past hi, outside a curve that ends at hi
            (strain_lo + (strain_hi - strain_lo) * k as f64 / (samples - 1) as f64).min(strain_hi)
        };
        let d = interpolate(a, strain)? - interpolate(b, strain)?;
        sum += d * d;
    }
    Some((sum / samples as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    const E: f64 = 86.2e6;
    const SY: f64 = 5.81e6;

    /// Elastic line from `offset` at zero strain up to `SY`, then slope `hardening`;
    /// strain step 1e-4 up to 0.2.
    fn bilinear(offset: f64, hardening: f64) -> Vec<CurvePoint> {
        let ey = (SY - offset) / E;
        (0..=2000)
            .map(|i| {
                let strain = i as f64 * 1e-4;
                let stress = if strain <= ey {
                    offset + E * strain
                } else {
                    SY + hardening * (strain - ey)
                };
                CurvePoint { strain, stress }
            })
            .collect()
    }

    fn rel(a: f64, b: f64) -> f64 {
        ((a - b) / b).abs()
    }

    #[test]
    fn bilinear_flat_recovers_modulus_and_yield() {
        let c = bilinear(0.0, 0.0);
        let fit = elastic_modulus(&c, 0.1, 0.5).unwrap();
        assert!(rel(fit.modulus, E) < 1e-9, "{}", fit.modulus);
        assert!(fit.intercept.abs() < 1e-6 * SY);
        assert!(rel(fit.window_lo, 0.1 * SY) < 1e-15);
        assert!(rel(fit.window_hi, 0.5 * SY) < 1e-15);
        assert!(fit.points > 200);
        assert!((fit.r_squared - 1.0).abs() < 1e-12);
        let (lo, hi) = plateau_window_after_peak(&c, &fit).unwrap();
        assert!(lo > SY / E && lo < SY / E + 0.01, "{lo}");
        assert!((hi - lo - PLATEAU_WIDTH).abs() < 1e-12);
        let y = yield_by_tangent_intersection(&c, &fit, lo, hi).unwrap();
        assert!(rel(y.strength, SY) < 1e-6, "{}", y.strength);
        assert!(rel(y.strain, SY / E) < 1e-6);
        assert_eq!(y.rule, "tangent-intersection");
    }

    #[test]
    fn locked_in_offset_goes_to_intercept() {
        let s0 = 1.0e6;
        let c = bilinear(s0, 0.0);
        let fit = elastic_modulus(&c, 0.1, 0.5).unwrap();
        assert!(rel(fit.modulus, E) < 1e-9);
        assert!(rel(fit.intercept, s0) < 1e-9);
        let (lo, hi) = plateau_window_after_peak(&c, &fit).unwrap();
        let y = yield_by_tangent_intersection(&c, &fit, lo, hi).unwrap();
        assert!(rel(y.strength, SY) < 1e-6);
        assert!(rel(y.strain, (SY - s0) / E) < 1e-6);
    }

    #[test]
    fn start_up_jitter_is_not_a_peak() {
        let mut c = bilinear(0.0, 0.0);
        c[0].stress = 2.0e3;
        c[1].stress = 1.0e3;
        let fp = first_peak(&c).unwrap();
        assert_eq!(fp.stress, SY);
        let fit = elastic_modulus(&c, 0.1, 0.5).unwrap();
        assert!(rel(fit.modulus, E) < 1e-9);
    }

    #[test]
    fn noisy_curve_modulus_within_one_percent() {
        // 1 % relative fluctuation (DEM noise scales with the force level) plus a small
        // additive part.
        let mut c = bilinear(0.0, 0.0);
        for (i, p) in c.iter_mut().enumerate() {
            let x = i as f64;
            p.stress += 0.01 * p.stress * (1.7 * x).sin() + 0.001 * SY * (0.37 * x + 1.0).sin();
        }
        let fit = elastic_modulus(&c, 0.1, 0.5).unwrap();
        assert!(rel(fit.modulus, E) < 0.01, "{}", fit.modulus);
        let (lo, hi) = plateau_window_after_peak(&c, &fit).unwrap();
        let y = yield_by_tangent_intersection(&c, &fit, lo, hi).unwrap();
        assert!(rel(y.strength, SY) < 0.01, "{}", y.strength);
    }

    #[test]
    fn softening_drop_uses_first_peak() {
        // Elastic to SY, drop to 0.3 SY (inside the stress window), then harden far
        // above SY. Only the pre-peak points may enter the fit.
        let ey = SY / E;
        let c: Vec<CurvePoint> = (0..=3000)
            .map(|i| {
                let strain = i as f64 * 1e-4;
                let stress = if strain <= ey {
                    E * strain
                } else if strain <= ey + 0.02 {
                    SY - 0.7 * SY * (strain - ey) / 0.02
                } else {
                    0.3 * SY + 200e6 * (strain - ey - 0.02)
                };
                CurvePoint { strain, stress }
            })
            .collect();
        assert!(peak(&c).unwrap().stress > 5.0 * SY);
        let fp = first_peak(&c).unwrap();
        assert!(rel(fp.stress, SY) < 1e-2 && fp.strain <= ey);
        let fit = elastic_modulus(&c, 0.1, 0.5).unwrap();
        assert!(rel(fit.window_hi, 0.5 * fp.stress) < 1e-15);
        assert!(rel(fit.modulus, E) < 1e-9, "{}", fit.modulus);
        assert!(fit.intercept.abs() < 1e-6 * SY);
        // The window starts at the first peak and spans the drop.
        let (lo, _) = plateau_window_after_peak(&c, &fit).unwrap();
        assert!(lo >= fp.strain && lo < ey + 0.002, "{lo}");
    }

    #[test]
    fn rising_plateau_intersection_is_exact() {
        let h = 12.0e6;
        let c = bilinear(0.0, h);
        let fit = elastic_modulus(&c, 0.1, 0.5).unwrap();
        assert!(rel(fit.modulus, E) < 1e-9);
        // The global maximum is the last point; the window must not start there.
        let (lo, hi) = plateau_window_after_peak(&c, &fit).unwrap();
        assert!(lo < 0.1 && hi - lo > 0.049, "{lo} {hi}");
        let y = yield_by_tangent_intersection(&c, &fit, lo, hi).unwrap();
        assert!(rel(y.strength, SY) < 1e-9, "{}", y.strength);
        assert!(rel(y.strain, SY / E) < 1e-9);
        // An explicit window far out on the plateau gives the same exact point.
        let y2 = yield_by_tangent_intersection(&c, &fit, 0.15, 0.2).unwrap();
        assert!(rel(y2.strength, SY) < 1e-9);
    }

    #[test]
    fn offset_rule_on_flat_plateau() {
        let c = bilinear(0.0, 0.0);
        let fit = elastic_modulus(&c, 0.1, 0.5).unwrap();
        let y = yield_by_offset(&c, &fit, 0.002).unwrap();
        assert_eq!(y.rule, "offset");
        assert!(rel(y.strength, SY) < 1e-9, "{}", y.strength);
        assert!(rel(y.strain, SY / E + 0.002) < 1e-9);
        // Rising plateau: crossing of SY + h (e - ey) with E (e - 0.002).
        let h = 12.0e6;
        let c = bilinear(0.0, h);
        let fit = elastic_modulus(&c, 0.1, 0.5).unwrap();
        let y = yield_by_offset(&c, &fit, 0.002).unwrap();
        let ey = SY / E;
        let e = (SY - h * ey + E * 0.002) / (E - h);
        assert!(rel(y.strain, e) < 1e-9);
        assert!(rel(y.strength, E * (e - 0.002)) < 1e-9);
    }

    #[test]
    fn end_of_linearity_on_bilinear() {
        let c = bilinear(0.0, 0.0);
        let fit = elastic_modulus(&c, 0.1, 0.5).unwrap();
        let p = end_of_linearity(&c, &fit, 0.02).unwrap();
        // First sample with E e - SY > 0.02 E e, i.e. e > SY / (0.98 E).
        let limit = SY / (0.98 * E);
        assert!(p.strain > limit && p.strain - 1e-4 <= limit, "{}", p.strain);
        assert_eq!(p.stress, SY);
        // A purely linear curve never departs.
        let lin: Vec<CurvePoint> = (0..100)
            .map(|i| CurvePoint {
                strain: i as f64 * 1e-3,
                stress: E * i as f64 * 1e-3,
            })
            .collect();
        let fit = elastic_modulus(&lin, 0.1, 0.5).unwrap();
        assert!(end_of_linearity(&lin, &fit, 0.02).is_none());
        // Its plateau window is empty and gives no yield point.
        let (lo, hi) = plateau_window_after_peak(&lin, &fit).unwrap();
        assert_eq!(lo, hi);
        assert!(yield_by_tangent_intersection(&lin, &fit, lo, hi).is_none());
    }

    #[test]
    fn rms_difference_cases() {
        let a = bilinear(0.0, 0.0);
        assert_eq!(rms_difference(&a, &a, 0.0, 0.2, 101), Some(0.0));
        let b: Vec<CurvePoint> = a
            .iter()
            .map(|p| CurvePoint {
                strain: p.strain,
                stress: p.stress + 1.0e6,
            })
            .collect();
        let r = rms_difference(&a, &b, 0.01, 0.15, 57).unwrap();
        assert!((r - 1.0e6).abs() < 1e-6, "{r}");
        // Range not covered, bad arguments.
        assert!(rms_difference(&a, &b, 0.0, 0.3, 10).is_none());
        assert!(rms_difference(&a, &b, -0.1, 0.1, 10).is_none());
        assert!(rms_difference(&a, &b, 0.1, 0.0, 10).is_none());
        assert!(rms_difference(&a, &b, 0.0, 0.1, 0).is_none());
        assert!(rms_difference(&a, &[], 0.0, 0.1, 10).is_none());
        assert_eq!(rms_difference(&a, &b, 0.05, 0.05, 1), Some(1.0e6));
        // lo + (hi - lo) rounds above hi here; the last sample must still be on the curve
        let (lo, hi) = (0.7000000000000001, 1.7500000000000002);
        assert!(lo + (hi - lo) > hi);
        let c = [
            CurvePoint {
                strain: lo,
                stress: 1.0,
            },
            CurvePoint {
                strain: hi,
                stress: 2.0,
            },
        ];
        assert_eq!(rms_difference(&c, &c, lo, hi, 3), Some(0.0));
    }

    #[test]
    fn interpolate_sorted_and_non_monotone() {
        let c = [
            CurvePoint {
                strain: 0.0,
                stress: 0.0,
            },
            CurvePoint {
                strain: 0.1,
                stress: 10.0,
            },
            CurvePoint {
                strain: 0.05,
                stress: 2.0,
            },
            CurvePoint {
                strain: 0.2,
                stress: 30.0,
            },
        ];
        assert_eq!(interpolate(&c, 0.0), Some(0.0));
        assert!((interpolate(&c, 0.05).unwrap() - 5.0).abs() < 1e-12);
        assert!((interpolate(&c, 0.1).unwrap() - 10.0).abs() < 1e-12);
        // 0.15 is first crossed on the last segment.
        assert!((interpolate(&c, 0.15).unwrap() - (2.0 + 28.0 * 0.1 / 0.15)).abs() < 1e-12);
        // 0.07 is crossed by the first and the third segment: the first one wins.
        assert!((interpolate(&c, 0.07).unwrap() - 7.0).abs() < 1e-12);
        assert_eq!(interpolate(&c, 0.2), Some(30.0));
        assert!(interpolate(&c, 0.25).is_none());
        assert!(interpolate(&c, -0.01).is_none());
        assert!(interpolate(&c, f64::NAN).is_none());
        assert_eq!(interpolate(&c[..1], 0.0), Some(0.0));
        assert!(interpolate(&c[..1], 0.1).is_none());
        // Zero-length segment.
        let flat = [c[1], c[1]];
        assert_eq!(interpolate(&flat, 0.1), Some(10.0));
    }

    #[test]
    fn none_on_empty_short_or_bad_curves() {
        let empty: [CurvePoint; 0] = [];
        assert!(peak(&empty).is_none());
        assert!(first_peak(&empty).is_none());
        assert!(elastic_modulus(&empty, 0.1, 0.5).is_none());
        assert!(interpolate(&empty, 0.0).is_none());
        let one = [CurvePoint {
            strain: 0.01,
            stress: 1.0e6,
        }];
        assert!(elastic_modulus(&one, 0.1, 0.5).is_none());
        let two = [
            CurvePoint {
                strain: 0.0,
                stress: 0.0,
            },
            CurvePoint {
                strain: 0.01,
                stress: 1.0e6,
            },
        ];
        // No point lies in [0.1, 0.5] x peak.
        assert!(elastic_modulus(&two, 0.1, 0.5).is_none());
        let fit = elastic_modulus(&two, 0.0, 1.0).unwrap();
        assert!(rel(fit.modulus, 1.0e8) < 1e-12);
        assert!(elastic_modulus(&two, 0.5, 0.1).is_none());
        assert!(elastic_modulus(&two, f64::NAN, 0.5).is_none());
        let nan = [
            two[0],
            CurvePoint {
                strain: f64::NAN,
                stress: 1.0,
            },
        ];
        assert!(peak(&nan).is_none());
        assert!(elastic_modulus(&nan, 0.0, 1.0).is_none());
        assert!(end_of_linearity(&empty, &fit, 0.02).is_none());
        assert!(plateau_window_after_peak(&empty, &fit).is_none());
        assert!(yield_by_offset(&empty, &fit, 0.002).is_none());
        assert!(yield_by_tangent_intersection(&empty, &fit, 0.0, 1.0).is_none());
        // A curve that never goes positive has no elastic window.
        let neg = [
            CurvePoint {
                strain: 0.0,
                stress: -1.0,
            },
            CurvePoint {
                strain: 0.1,
                stress: -2.0,
            },
        ];
        assert!(elastic_modulus(&neg, 0.1, 0.5).is_none());
    }

    #[test]
    fn parallel_plateau_gives_none() {
        let lin: Vec<CurvePoint> = (0..100)
            .map(|i| CurvePoint {
                strain: i as f64 * 1e-3,
                stress: E * i as f64 * 1e-3,
            })
            .collect();
        let fit = elastic_modulus(&lin, 0.1, 0.5).unwrap();
        assert!(yield_by_tangent_intersection(&lin, &fit, 0.05, 0.09).is_none());
    }
}
