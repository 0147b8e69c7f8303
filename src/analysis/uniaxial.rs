//! The measurements of a uniaxial compression test from its stress-strain table, with the
//! rule behind each (spec Section 7), and the paper's reference figures to set beside them.

use serde::{Deserialize, Serialize};

use super::curve::{self, CurvePoint};

/// The stress window of the elastic fit, as fractions of the first-peak stress.
pub const ELASTIC_WINDOW: (f64, f64) = (0.1, 0.5);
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
    let fit = curve::elastic_modulus(curve, ELASTIC_WINDOW.0, ELASTIC_WINDOW.1)?;
    let (lo, hi) = curve::plateau_window_after_peak(curve, &fit)?;
    let y = curve::yield_by_tangent_intersection(curve, &fit, lo, hi)?;
    let peak = curve::peak(curve)?;
    let eol = curve::end_of_linearity(curve, &fit, LINEARITY_TOLERANCE).map(|p| p.strain);
    Some(UniaxialResult {
        elastic_modulus_pa: fit.modulus,
        elastic_modulus_rule: format!(
            "least squares over stresses {:.0}-{:.0}% of the first peak ({:.3e}-{:.3e} Pa, {} points, r2 {:.4})",
            ELASTIC_WINDOW.0 * 100.0,
            ELASTIC_WINDOW.1 * 100.0,
            fit.window_lo,
            fit.window_hi,
            fit.points,
            fit.r_squared
        ),
        yield_strength_pa: y.strength,
        yield_strain: y.strain,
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
}
