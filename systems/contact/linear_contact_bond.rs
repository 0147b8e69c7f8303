//! Linear contact bond (PFC LCB, spec Section 4).
//!
//! Bonded: linear in tension down to `-T_F` (then the bond breaks and both forces vanish)
//! and a shear spring not limited by friction up to `S_F` (see [`super::shear`]). Broken or
//! never bonded: linear with friction. A broken bond never re-forms.

use super::model::LinearContactBondParams;
use super::stiffness::PairSize;
use crate::components::{ContactState, flags};

/// Normal force; returns `(Fn, broke)` where `broke` says the bond failed in tension now.
#[inline]
pub fn normal_force(
    params: &LinearContactBondParams,
    kn: f64,
    state: &mut ContactState,
    overlap: f64,
    size: PairSize,
) -> (f64, bool) {
    tension(kn * overlap, state, params.strength.forces(size).0)
}

/// The tension rule of bonded laws (LCB and CSB, spec Section 4): a bond holds a trial force
/// down to `-T_F` and breaks below it (both forces vanish, the bond never re-forms); without
/// a bond there is no tension. Returns `(Fn, broke)`.
#[inline]
pub fn tension(trial: f64, state: &mut ContactState, tensile_strength: f64) -> (f64, bool) {
    if state.has(flags::BONDED) {
        if trial < -tensile_strength {
            state.flags = (state.flags & !flags::BONDED) | flags::BROKEN;
            return (0.0, true);
        }
        (trial, false)
    } else {
        (trial.max(0.0), false)
    }
}

#[cfg(test)]
mod tests {
    use super::super::model::{BondStrength, StrengthUnit};
    use super::super::shear;
    use super::super::stiffness::StiffnessRule;
    use super::*;
    use glam::DVec3;

    fn params() -> LinearContactBondParams {
        LinearContactBondParams {
            stiffness: StiffnessRule::Direct {
                kn: 100.0,
                ks: 50.0,
            },
            friction: 0.5,
            strength: BondStrength {
                tensile: 2.0,
                shear: 3.0,
                unit: StrengthUnit::Force,
            },
        }
    }

    fn bonded() -> ContactState {
        ContactState {
            flags: flags::BONDED,
            ..Default::default()
        }
    }

    #[test]
    fn breaks_in_tension_at_minus_tf() {
        let p = params();
        let size = PairSize::balls(1.0, 1.0);
        let mut s = bonded();
        // -T_F exactly: still holds
        let (f, broke) = normal_force(&p, 100.0, &mut s, -0.02, size);
        assert!(!broke);
        assert!((f + 2.0).abs() < 1e-12);
        // beyond: breaks, force zero, never re-forms
        let (f, broke) = normal_force(&p, 100.0, &mut s, -0.0201, size);
        assert!(broke);
        assert_eq!(f, 0.0);
        assert!(s.has(flags::BROKEN) && !s.has(flags::BONDED));
        let (f, _) = normal_force(&p, 100.0, &mut s, -0.01, size);
        assert_eq!(f, 0.0, "a broken bond carries no tension");
        let (f, _) = normal_force(&p, 100.0, &mut s, 0.01, size);
        assert!((f - 1.0).abs() < 1e-12, "compression continues linear");
    }

    #[test]
    fn breaks_in_shear_at_sf_and_keeps_friction_limited_force() {
        let p = params();
        let n = DVec3::Z;
        let mut s = bonded();
        let mut fs = DVec3::ZERO;
        let mut fn_ = 4.0; // compressive, so mu Fn = 2.0
        // shear displacement 0.06 -> |Fs| = 3.0 = S_F: holds (not beyond)
        let broke = shear::update(
            &mut fs,
            &mut fn_,
            &mut s,
            50.0,
            n,
            DVec3::new(0.06, 0.0, 0.0),
            p.friction,
            3.0,
        );
        assert!(!broke);
        assert!((fs.length() - 3.0).abs() < 1e-12);
        // a little more: the bond breaks, the contact continues as linear with friction mu
        let broke = shear::update(
            &mut fs,
            &mut fn_,
            &mut s,
            50.0,
            n,
            DVec3::new(0.001, 0.0, 0.0),
            p.friction,
            3.0,
        );
        assert!(broke);
        assert!(s.has(flags::BROKEN) && !s.has(flags::BONDED));
        assert!((fs.length() - 2.0).abs() < 1e-12, "capped at mu Fn");
        assert_eq!(fn_, 4.0);
    }

    #[test]
    fn shear_break_in_tension_zeroes_both_forces() {
        let n = DVec3::Z;
        let mut s = bonded();
        let mut fs = DVec3::ZERO;
        let mut fn_ = -1.0; // tensile but within T_F
        let broke = shear::update(
            &mut fs,
            &mut fn_,
            &mut s,
            50.0,
            n,
            DVec3::new(0.1, 0.0, 0.0),
            0.5,
            3.0,
        );
        assert!(broke);
        assert_eq!(fn_, 0.0);
        assert_eq!(fs, DVec3::ZERO);
    }
}
