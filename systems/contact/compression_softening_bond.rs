//! Compression-softening bond (CSB), the paper's model (Dong et al. 2023, Section 3.1,
//! Eq. 1-2, Fig. 10-11; spec Section 4).
//!
//! Elastic-brittle-plastic in compression, written with a plastic overlap `delta_p` so that a
//! crushed contact keeps its permanent set:
//! 1. trial `Ft = kn (delta - delta_p)`; unloading and reloading are elastic with `kn`;
//! 2. first time `delta >= delta_y = delta_ref + eps_y (R1 + R2)`: yielded,
//!    `F_y = kn (delta_y - delta_p)`
//!    (the elastic force at the yield point, so it does not depend on where a time step
//!    lands), residual `F_r = RSC F_y`: the brittle drop;
//! 3. yielded and `Ft > F_r`: plastic flow, `delta_p = delta - F_r / kn`, `Fn = F_r`;
//! 4. tension: bonded breaks at `Ft < -T_F` (both forces vanish); unbonded `Fn = max(0, Ft)`;
//! 5. shear as LCB ([`super::shear`]).
//!
//! The permanent set lasts as long as the contact's row: bonded rows stay in the table at any
//! distance, but an unbonded crushed contact whose balls part beyond the Verlet skin leaves
//! it (as PFC deletes a contact that leaves its detection range), and meets again as a fresh
//! contact with `delta_p = 0`. In the paper's uniaxial test (the README's main job) the
//! count of yielded contacts never falls over the 411 rows of its `stress_strain.csv`.
//!
//! `delta_ref` is the overlap at which the bond was made force-free: 0 for the spec's
//! reading (a bond made at touching), the bonding-time overlap when a packed sample is bonded
//! with `reference = "current"` (then `delta_p` starts at `delta_ref` too, and yield counts
//! the compression since bonding; see docs/reproduction.md for why the paper needs it).

use super::model::CsbParams;
use super::stiffness::PairSize;
use crate::components::{ContactState, flags};

/// Normal force; returns `(Fn, broke)` where `broke` says the bond failed in tension now.
#[inline]
pub fn normal_force(
    params: &CsbParams,
    kn: f64,
    state: &mut ContactState,
    overlap: f64,
    size: PairSize,
) -> (f64, bool) {
    let mut trial = kn * (overlap - state.plastic_overlap);
    if !state.has(flags::YIELDED) {
        let yield_overlap = state.reference_overlap + params.yield_strain * size.length;
        if overlap >= yield_overlap {
            state.flags |= flags::YIELDED;
            // never negative: plastic overlap never exceeds the yield overlap before yield
            state.yield_force = (kn * (yield_overlap - state.plastic_overlap)).max(0.0);
        }
    }
    if state.has(flags::YIELDED) {
        let residual = params.rsc * state.yield_force;
        if trial > residual {
            state.plastic_overlap = overlap - residual / kn;
            trial = residual;
        }
    }
    super::linear_contact_bond::tension(trial, state, params.strength.forces(size).0)
}

#[cfg(test)]
mod tests {
    use super::super::model::{BondStrength, StrengthUnit};
    use super::super::stiffness::StiffnessRule;
    use super::*;

    fn paper_check() -> CsbParams {
        CsbParams {
            stiffness: StiffnessRule::Direct { kn: 20.0, ks: 10.0 },
            friction: 0.0,
            strength: BondStrength {
                tensile: 0.0,
                shear: 0.0,
                unit: StrengthUnit::Force,
            },
            yield_strain: 0.1,
            rsc: 0.3,
        }
    }

    /// The spec's exact piecewise-linear path of the two-ball check.
    fn expected(overlap: f64, phase: u8) -> f64 {
        match phase {
            0 if overlap < 0.1 => 20.0 * overlap,
            0 => 0.6,
            1 => (20.0 * (overlap - 0.17)).max(0.0),
            _ => (20.0 * (overlap - 0.17)).clamp(0.0, 0.6),
        }
    }

    #[test]
    fn two_ball_path_at_law_level() {
        let p = paper_check();
        let size = PairSize::balls(0.5, 0.5);
        let mut s = ContactState {
            ..Default::default()
        };
        let check = |d: f64, phase: u8, s: &mut ContactState| {
            let (f, _) = normal_force(&p, 20.0, s, d, size);
            let e = expected(d, phase);
            assert!((f - e).abs() <= 1e-12, "overlap {d}: {f} vs {e}");
        };
        for i in 0..=200 {
            check(i as f64 * 1e-3, 0, &mut s);
        }
        assert!(s.has(flags::YIELDED));
        assert!((s.yield_force - 2.0).abs() < 1e-12);
        for i in (0..=200).rev() {
            check(i as f64 * 1e-3, 1, &mut s);
        }
        for i in 0..=300 {
            check(i as f64 * 1e-3, 2, &mut s);
        }
        assert!((s.plastic_overlap - (0.3 - 0.03)).abs() < 1e-12);
    }

    #[test]
    fn rsc_one_is_elastic_perfectly_plastic_and_rsc_zero_carries_nothing_after_yield() {
        let size = PairSize::balls(0.5, 0.5);
        for (rsc, after) in [(1.0, 2.0), (0.0, 0.0)] {
            let p = CsbParams {
                rsc,
                ..paper_check()
            };
            let mut s = ContactState {
                ..Default::default()
            };
            normal_force(&p, 20.0, &mut s, 0.05, size);
            let (f, _) = normal_force(&p, 20.0, &mut s, 0.15, size);
            assert!((f - after).abs() < 1e-12, "rsc {rsc}: {f}");
            let (f, _) = normal_force(&p, 20.0, &mut s, 0.25, size);
            assert!((f - after).abs() < 1e-12);
        }
    }

    #[test]
    fn bonded_tension_breaks_at_minus_tf() {
        let p = CsbParams {
            strength: BondStrength {
                tensile: 1.0,
                shear: 1.0,
                unit: StrengthUnit::Force,
            },
            ..paper_check()
        };
        let size = PairSize::balls(0.5, 0.5);
        let mut s = ContactState {
            flags: flags::BONDED,
            ..Default::default()
        };
        let (f, broke) = normal_force(&p, 20.0, &mut s, -0.04, size);
        assert!(!broke && (f + 0.8).abs() < 1e-12);
        let (f, broke) = normal_force(&p, 20.0, &mut s, -0.06, size);
        assert!(broke && f == 0.0);
        let (f, _) = normal_force(&p, 20.0, &mut s, -0.01, size);
        assert_eq!(f, 0.0);
    }

    #[test]
    fn a_bond_made_at_an_overlap_is_force_free_there_and_yields_eps_y_later() {
        let p = paper_check();
        let size = PairSize::balls(0.5, 0.5);
        let mut s = ContactState {
            flags: flags::BONDED,
            plastic_overlap: 0.05,
            reference_overlap: 0.05,
            ..Default::default()
        };
        let (f, _) = normal_force(&p, 20.0, &mut s, 0.05, size);
        assert_eq!(f, 0.0);
        let (f, _) = normal_force(&p, 20.0, &mut s, 0.149, size);
        assert!((f - 1.98).abs() < 1e-12 && !s.has(flags::YIELDED));
        let (f, _) = normal_force(&p, 20.0, &mut s, 0.1501, size);
        assert!(s.has(flags::YIELDED));
        assert!((s.yield_force - 2.0).abs() < 1e-12 && (f - 0.6).abs() < 1e-12);
    }

    #[test]
    fn stress_strengths_scale_with_the_bond_area() {
        let strength = BondStrength {
            tensile: 1.5e3,
            shear: 1.5e3,
            unit: StrengthUnit::Stress,
        };
        let size = PairSize::balls(1e-4, 2e-4);
        let (t, s) = strength.forces(size);
        let a = std::f64::consts::PI * 1e-8;
        assert!((t - 1.5e3 * a).abs() < 1e-18 && (s - 1.5e3 * a).abs() < 1e-18);
    }
}
