//! Contact stiffness from the deformability method (spec Section 3; PFC's `emod`, `kratio`).
//!
//! `kn = A E* / L`, `ks = kn / kratio`, with `A = pi r^2`, `r = min(R1, R2)` and
//! `L = R1 + R2` for two balls; `r = R`, `L = R` for a ball on a wall (so `kn = pi R E*`).

use serde::{Deserialize, Serialize};

/// How a contact's stiffnesses are set.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum StiffnessRule {
    /// Deformability method: effective modulus `emod` (Pa) and `kratio = kn / ks`.
    Deformability {
        /// Effective modulus E*, Pa.
        emod: f64,
        /// Normal-to-shear stiffness ratio.
        kratio: f64,
    },
    /// Stiffnesses given directly (the paper's two-ball check uses kn = 20).
    Direct {
        /// Normal stiffness, N/m.
        kn: f64,
        /// Shear stiffness, N/m.
        ks: f64,
    },
}

/// Sizes of a contact that the laws need: the bond radius and the contact length.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairSize {
    /// `r = min(R1, R2)` (or `R` on a wall): the radius of the bond cross-section.
    pub radius: f64,
    /// `L = R1 + R2` (or `R` on a wall): the length the strains refer to.
    pub length: f64,
}

impl PairSize {
    /// Two balls.
    pub fn balls(r1: f64, r2: f64) -> Self {
        Self {
            radius: r1.min(r2),
            length: r1 + r2,
        }
    }
    /// A ball on a wall (the wall is a ball of infinite radius).
    pub fn wall(r: f64) -> Self {
        Self {
            radius: r,
            length: r,
        }
    }
    /// Bond cross-section `pi r^2`, m^2: turns strengths given as stresses into forces.
    pub fn area(&self) -> f64 {
        std::f64::consts::PI * self.radius * self.radius
    }
}

impl StiffnessRule {
    /// `(kn, ks)` for a contact of the given size.
    pub fn stiffness(&self, size: PairSize) -> (f64, f64) {
        match *self {
            StiffnessRule::Deformability { emod, kratio } => {
                let kn = size.area() * emod / size.length;
                (kn, kn / kratio)
            }
            StiffnessRule::Direct { kn, ks } => (kn, ks),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn ball_wall_is_pi_r_emod() {
        let rule = StiffnessRule::Deformability {
            emod: 1.2e8,
            kratio: 2.0,
        };
        let r = 1.7e-4;
        let (kn, ks) = rule.stiffness(PairSize::wall(r));
        assert!((kn - PI * r * 1.2e8).abs() <= 1e-12 * kn);
        assert!((ks - kn / 2.0).abs() <= 1e-12 * kn);
    }

    #[test]
    fn unequal_balls_use_the_smaller_radius_and_the_sum() {
        let rule = StiffnessRule::Deformability {
            emod: 1.0e8,
            kratio: 1.5,
        };
        let (r1, r2) = (1.0e-4, 3.0e-4);
        let (kn, ks) = rule.stiffness(PairSize::balls(r1, r2));
        let expected = PI * r1 * r1 * 1.0e8 / (r1 + r2);
        assert!((kn - expected).abs() <= 1e-12 * expected);
        assert!((ks - expected / 1.5).abs() <= 1e-12 * expected);
        // symmetric in the two balls
        let (kn2, _) = rule.stiffness(PairSize::balls(r2, r1));
        assert_eq!(kn, kn2);
    }

    #[test]
    fn direct_is_passed_through() {
        let rule = StiffnessRule::Direct { kn: 20.0, ks: 10.0 };
        assert_eq!(rule.stiffness(PairSize::balls(0.5, 0.5)), (20.0, 10.0));
    }
}
