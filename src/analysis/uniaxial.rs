//! The measurements of a uniaxial compression test from its stress-strain table, with the
//! rule behind each (spec Section 7), and the paper's reference figures to set beside them.

use serde::{Deserialize, Serialize};

use super::curve::{self, CurvePoint};

/// The stress window of the elastic fit, as fractions of its reference stress (see
/// [`elastic_fit`]).
pub const ELASTIC_WINDOW: (f64, f64) = (0.1, 0.5);
/// Most rounds of [`elastic_fit`]'s fixed point (it settles in two or three).
const YIELD_REFERENCE_ROUNDS: usize = 20;

/// The stress the elastic window is a fraction of.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ElasticReference {
    /// The first peak, ended by a drop.
    FirstPeak,
    /// The yield strength, where the curve has no drop (a flat or rising plateau); `settled`
    /// says the fit and the yield reached a fixed point within the rounds allowed.
    YieldStrength {
        /// Whether the last round gave the same points as the one before.
        settled: bool,
    },
    /// The largest stress: a curve without a drop whose yield point could not be found.
    LargestStress,
}

impl ElasticReference {
    /// How the rule names it in `elastic_modulus_rule`.
    pub fn describe(self) -> &'static str {
        match self {
            Self::FirstPeak => "the first peak",
            Self::YieldStrength { settled: true } => {
                "the yield strength (no drop after the first peak; fixed point with the yield rule)"
            }
            Self::YieldStrength { settled: false } => {
                "the yield strength (no drop after the first peak; the yield rule's last round, not settled)"
            }
            Self::LargestStress => {
                "the largest stress (no drop after the first peak, and no yield point to refer to)"
            }
        }
    }
}

/// The elastic line of a curve: least squares over the stresses [`ELASTIC_WINDOW`] of the
/// first peak when a drop ends it. A flat or rising plateau has no such peak, and its
/// maximum is wherever the test stopped, so a window of that would move with the test's end
/// strain (and with RSC, which tilts the plateau): there the window is a fraction of the
/// yield strength, found as the fixed point of the fit and the tangent-intersection yield.
pub fn elastic_fit(curve: &[CurvePoint]) -> Option<(curve::ElasticFit, ElasticReference)> {
    let (lo, hi) = ELASTIC_WINDOW;
    let mut fit = curve::elastic_modulus(curve, lo, hi)?;
    let (_, by_drop) = curve::first_peak_index(curve)?;
    if by_drop {
        return Some((fit, ElasticReference::FirstPeak));
    }
    let mut reference = ElasticReference::LargestStress;
    for _ in 0..YIELD_REFERENCE_ROUNDS {
        let Some((_, y)) = yield_point(curve, &fit) else {
            break;
        };
        let Some(next) = curve::elastic_modulus_relative_to(curve, y.strength, lo, hi) else {
            break;
        };
        // the same points give the same line: a fixed point
        let settled = next.points == fit.points && next.modulus == fit.modulus;
        fit = next;
        reference = ElasticReference::YieldStrength { settled };
        if settled {
            break;
        }
    }
    Some((fit, reference))
}

/// The tangent-intersection yield point of `curve` against the elastic line `fit`, with the
/// strain window of the plateau line it was found with.
fn yield_point(
    curve: &[CurvePoint],
    fit: &curve::ElasticFit,
) -> Option<((f64, f64), curve::YieldPoint)> {
    let window = curve::plateau_window_after_peak(curve, fit)?;
    let y = curve::yield_by_tangent_intersection(curve, fit, window.0, window.1)?;
    Some((window, y))
}
/// Relative departure from the elastic line that ends linearity.
pub const LINEARITY_TOLERANCE: f64 = 0.02;

/// What a uniaxial test measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct UniaxialResult {
    /// Slope of the linear stage, Pa.
    pub elastic_modulus_pa: f64,
    /// How it was measured.
    pub elastic_modulus_rule: String,
    /// Stress at the end of linearity / start of the plateau, Pa.
    pub yield_strength_pa: f64,
    /// Strain at the yield point.
    pub yield_strain: f64,
    /// How it was measured.
    pub yield_rule: String,
    /// Strain window of the plateau line the yield rule fitted (`calibrate` takes the plateau
    /// slope over it).
    pub plateau_window: (f64, f64),
    /// Largest stress of the curve, Pa.
    pub peak_stress_pa: f64,
    /// Strain where the curve leaves the elastic line by more than the tolerance.
    pub end_of_linearity_strain: Option<f64>,
    /// Stress of the curve's first row, Pa: the locked-in stress as the loading's first
    /// record saw it (a row every `every` steps, so a little strain in), not a fit's
    /// intercept.
    pub initial_stress_pa: f64,
}

/// Measures E, yield, peak and end of linearity of a curve.
pub fn measure(curve: &[CurvePoint]) -> Option<UniaxialResult> {
    let (fit, reference) = elastic_fit(curve)?;
    let ((lo, hi), y) = yield_point(curve, &fit)?;
    let peak = curve::peak(curve)?;
    let eol = curve::end_of_linearity(curve, &fit, LINEARITY_TOLERANCE).map(|p| p.strain);
    Some(UniaxialResult {
        elastic_modulus_pa: fit.modulus,
        elastic_modulus_rule: format!(
            "least squares over stresses {:.0}-{:.0}% of {} ({:.3e}-{:.3e} Pa, {} points, r2 {:.4})",
            ELASTIC_WINDOW.0 * 100.0,
            ELASTIC_WINDOW.1 * 100.0,
            reference.describe(),
            fit.window_lo,
            fit.window_hi,
            fit.points,
            fit.r_squared
        ),
        yield_strength_pa: y.strength,
        yield_strain: y.strain,
        plateau_window: (lo, hi),
        yield_rule: format!(
            "{}: elastic line meets the plateau line fitted over strain {:.4}-{:.4}",
            y.rule, lo, hi
        ),
        peak_stress_pa: peak.stress,
        end_of_linearity_strain: eol,
        initial_stress_pa: curve.first().map(|p| p.stress).unwrap_or(0.0),
    })
}

/// The paper's figures (assets/paper_reference.toml).
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct PaperReference {
    /// Uniaxial test.
    pub uniaxial: UniaxialReference,
    /// Cyclic test.
    pub cyclic: CyclicReference,
}

/// The paper's uniaxial figures.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct UniaxialReference {
    /// Experiment E, Pa.
    pub experiment_elastic_modulus_pa: f64,
    /// Experiment yield strength, Pa.
    pub experiment_yield_strength_pa: f64,
    /// Paper's simulation E, Pa.
    pub simulation_elastic_modulus_pa: f64,
    /// Paper's simulation yield strength, Pa.
    pub simulation_yield_strength_pa: f64,
    /// Experiment end of linearity.
    pub experiment_end_of_linearity_strain: f64,
}

/// The paper's cyclic figures.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct CyclicReference {
    /// Experiment E, Pa.
    pub experiment_elastic_modulus_pa: f64,
    /// Experiment yield strength, Pa.
    pub experiment_yield_strength_pa: f64,
    /// Residual strain at cycle 1.
    pub residual_strain_cycle_1: f64,
    /// Residual strain at cycle 9.
    pub residual_strain_cycle_9: f64,
}

/// The reference figures shipped in `assets/`.
pub fn paper_reference() -> PaperReference {
    // the asset is part of the build; a parse failure is a build defect caught by the tests
    toml::from_str(include_str!("../../assets/paper_reference.toml"))
        .expect("assets/paper_reference.toml is valid")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_asset_parses() {
        let r = paper_reference();
        assert_eq!(r.uniaxial.simulation_elastic_modulus_pa, 86.2e6);
    }

    #[test]
    fn bilinear_curve_with_offset() {
        let curve: Vec<CurvePoint> = (0..=400)
            .map(|i| {
                let e = i as f64 * 0.0005;
                let s = 0.4e6
                    + if e < 0.06 {
                        80e6 * e
                    } else {
                        4.8e6 + 5e6 * (e - 0.06)
                    };
                CurvePoint {
                    strain: e,
                    stress: s,
                }
            })
            .collect();
        let r = measure(&curve).unwrap();
        assert!((r.elastic_modulus_pa - 80e6).abs() < 1e-3 * 80e6, "{r:?}");
        assert!((r.yield_strength_pa - 5.2e6).abs() < 0.01 * 5.2e6, "{r:?}");
        assert_eq!(r.initial_stress_pa, 0.4e6);
    }

    /// A softly curved elastic stage, a knee at strain 0.06 and a rising plateau.
    fn rising_plateau(end: f64, plateau_slope: f64) -> Vec<CurvePoint> {
        let n = (end / 0.0005).round() as usize;
        (0..=n)
            .map(|i| {
                let e = i as f64 * 0.0005;
                let elastic = |e: f64| 100e6 * e * (1.0 - 2.0 * e);
                let s = if e < 0.06 {
                    elastic(e)
                } else {
                    elastic(0.06) + plateau_slope * (e - 0.06)
                };
                CurvePoint {
                    strain: e,
                    stress: s,
                }
            })
            .collect()
    }

    /// On a plateau that keeps rising, E does not depend on where the test stops, and
    /// little on the plateau's slope (what RSC sets; it moves the yield point a little): the
    /// window is a fraction of the yield strength. Relative to the last, largest stress it
    /// moved with both.
    #[test]
    fn e_of_a_rising_plateau_is_the_same_whatever_the_end_strain() {
        let e = |c: &[CurvePoint]| measure(c).expect("measured").elastic_modulus_pa;
        let old = |c: &[CurvePoint]| curve::elastic_modulus(c, 0.1, 0.5).expect("fit").modulus;
        let (short, long) = (rising_plateau(0.12, 10e6), rising_plateau(0.2, 10e6));
        let steep = rising_plateau(0.2, 20e6);
        assert_eq!(e(&short), e(&long));
        assert_ne!(old(&short), old(&long), "the old window moved with the end");
        let change = |a: f64, b: f64| (a / b - 1.0).abs();
        assert!(change(e(&steep), e(&long)) < 0.002);
        assert!(change(e(&steep), e(&long)) < 0.5 * change(old(&steep), old(&long)));
        let r = measure(&long).expect("measured");
        assert!(
            r.elastic_modulus_rule.contains("of the yield strength"),
            "{}",
            r.elastic_modulus_rule
        );
        // a curve whose first peak ends in a drop keeps the first peak's window
        let mut dropping = rising_plateau(0.08, 0.0);
        let last = dropping.last().copied().expect("points");
        dropping.extend((1..=40).map(|i| CurvePoint {
            strain: last.strain + i as f64 * 0.0005,
            stress: last.stress * (1.0 - 0.004 * i as f64),
        }));
        let r = measure(&dropping).expect("measured");
        assert!(
            r.elastic_modulus_rule.contains("of the first peak"),
            "{}",
            r.elastic_modulus_rule
        );
    }
}
