//! Hooke law with shear history, exactly as LAMMPS `pair gran/hooke/history` and
//! `fix wall/gran hooke/history` (classic code, LAMMPS 29Sep2021) define it; see
//! `docs/peers-lammps.md` sections 3 and 4 for the source lines.
//!
//! In csbdem's frame (normal `n` from body 1 to body 2, velocities of body 2 relative to
//! body 1, forces on body 2) the law reads:
//!
//! - normal: `Fn = kn delta - m_eff gamma_n v_n`, signed, **not** clamped (fast separation
//!   gives tension, as in LAMMPS without `limit_damping`);
//! - tangential relative velocity at the contact `v_tr`, with each ball's **full** radius as
//!   the lever arm (not `R - delta/2`);
//! - history `xi += v_tr dt`, then projected onto the tangent plane (no rescale);
//! - `Ft = -(kt xi + m_eff gamma_t v_tr)`; if `|Ft| > mu |Fn|`, `Ft` is scaled down to the cap
//!   and the history is rescaled so that its elastic part is the capped force minus the
//!   dashpot (LAMMPS's `shear = (fn/fs)(shear + meff gammat vtr/kt) - meff gammat vtr/kt`);
//! - torques `-R (n x Ft)` on each ball; history erased as soon as the bodies separate;
//! - `m_eff = m1 m2 / (m1 + m2)`, or the ball's mass against a wall.
//!
//! The history is stored as the elastic shear force `S = -kt xi` in the contact's
//! `ShearForce` column, so the column keeps its meaning (shear spring force, N) for outputs;
//! the algebra above is the same with `xi = -S / kt` (and stays finite for `kt = 0`).

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::systems::lanes::{LaneMask, Lanes, Vec3s};

/// Parameters of LAMMPS `gran/hooke/history kn kt gamma_n gamma_t xmu dampflag=1`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HookeHistoryParams {
    /// Normal spring, N/m.
    pub kn: f64,
    /// Tangential spring, N/m.
    pub kt: f64,
    /// Normal viscous damping, 1/s (multiplied by the effective mass).
    pub gamma_n: f64,
    /// Tangential viscous damping, 1/s (multiplied by the effective mass).
    pub gamma_t: f64,
    /// Coulomb friction coefficient on `|Fn|` (damping part included).
    pub friction: f64,
}

/// What one evaluation of the law gives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HookeHistoryForce {
    /// Signed normal force along `n` on body 2 (positive pushes the bodies apart).
    pub normal: f64,
    /// Tangential force on body 2 (spring + dashpot, capped).
    pub tangential: DVec3,
    /// Whether the Coulomb cap acted.
    pub sliding: bool,
}

/// One step of the law for a touching contact (`overlap >= 0`).
///
/// `spring` is the stored elastic shear force `-kt xi` (updated in place), `n` the unit
/// normal from body 1 to body 2, `relative_velocity` the velocity of body 2's surface
/// relative to body 1's at the contact (spin terms with full radii), `m_eff` the effective
/// mass, `dt` the time step.
#[inline(always)]
pub fn force(
    p: &HookeHistoryParams,
    spring: &mut DVec3,
    overlap: f64,
    n: DVec3,
    relative_velocity: DVec3,
    m_eff: f64,
    dt: f64,
) -> HookeHistoryForce {
    let vn = relative_velocity.dot(n);
    let normal = p.kn * overlap - m_eff * p.gamma_n * vn;
    let vtr = relative_velocity - vn * n;
    // xi += vtr dt; |xi| is measured after the increment, before the projection
    let mut s = *spring - p.kt * dt * vtr;
    let had_history = s != DVec3::ZERO;
    s -= s.dot(n) * n;
    let dashpot = m_eff * p.gamma_t * vtr;
    let mut ft = s - dashpot;
    let cap = p.friction * normal.abs();
    let mag2 = ft.length_squared();
    let sliding = mag2 > cap * cap;
    if sliding {
        if had_history {
            ft *= cap / mag2.sqrt();
            // elastic part of the capped force: -kt xi' = ft' + m_eff gamma_t vtr
            s = ft + dashpot;
        } else {
            ft = DVec3::ZERO;
        }
    }
    *spring = s;
    HookeHistoryForce {
        normal,
        tangential: ft,
        sliding,
    }
}

/// What one evaluation of the law gives for a group of contacts.
#[derive(Clone, Copy, Debug)]
pub struct HookeHistoryForces<L: Lanes> {
    /// Signed normal forces.
    pub normal: L,
    /// Tangential forces.
    pub tangential: Vec3s<L>,
    /// Where the Coulomb cap acted.
    pub sliding: L::Mask,
}

/// [`force`] for [`LANES`](crate::systems::lanes::LANES) touching contacts at once, operation for
/// operation, so each contact gets the bits of [`force`]; its branches become selects, and
/// the cap's square root and division run only when a contact of the group slides.
#[inline(always)]
pub fn force_lanes<L: Lanes>(
    p: &HookeHistoryParams,
    spring: &mut Vec3s<L>,
    overlap: L,
    n: Vec3s<L>,
    relative_velocity: Vec3s<L>,
    m_eff: L,
    dt: f64,
) -> HookeHistoryForces<L> {
    let splat = L::splat;
    let vn = relative_velocity.dot(n);
    let normal = splat(p.kn) * overlap - m_eff * splat(p.gamma_n) * vn;
    let vtr = relative_velocity - vn * n;
    let mut s = *spring - splat(p.kt * dt) * vtr;
    let had_history = s.ne_zero();
    s = s - s.dot(n) * n;
    let dashpot = m_eff * splat(p.gamma_t) * vtr;
    let mut ft = s - dashpot;
    let cap = splat(p.friction) * normal.abs();
    let mag2 = ft.length_squared();
    let sliding = mag2.gt(cap * cap);
    if sliding.any() {
        let capped = sliding.and(had_history);
        let scaled = (cap / mag2.sqrt()) * ft;
        s = capped.select3(scaled + dashpot, s);
        ft = capped.select3(scaled, sliding.select3(Vec3s::zero(), ft));
    }
    *spring = s;
    HookeHistoryForces {
        normal,
        tangential: ft,
        sliding,
    }
}

/// Effective mass of two bodies; an infinite `m2` (a wall) gives `m1`.
#[inline(always)]
pub fn effective_mass(m1: f64, m2: f64) -> f64 {
    if m2.is_finite() {
        m1 * m2 / (m1 + m2)
    } else {
        m1
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::systems::lanes::{LANES, LaneWork};

    /// The benchmark's parameters (`lammps/in.bench`).
    fn bench() -> HookeHistoryParams {
        crate::bench::peer_params()
    }

    #[test]
    fn normal_is_spring_minus_dashpot_and_can_pull() {
        let p = bench();
        let mut s = DVec3::ZERO;
        let m = 2.0e-8;
        // approaching (v_n < 0) adds to the spring
        let f = force(
            &p,
            &mut s,
            1e-6,
            DVec3::Z,
            DVec3::new(0.0, 0.0, -0.1),
            m,
            1e-7,
        );
        assert!((f.normal - (3.0e4 * 1e-6 + m * 5.0e5 * 0.1)).abs() < 1e-15);
        // fast separation: tension, not clamped
        let f = force(
            &p,
            &mut s,
            1e-8,
            DVec3::Z,
            DVec3::new(0.0, 0.0, 1.0),
            m,
            1e-7,
        );
        assert!(f.normal < 0.0);
    }

    /// The single-contact check of docs/peers-lammps.md 2.3, which LAMMPS 29Sep2021 passes:
    /// one ball on a wall, overlap 1e-6, sliding at 0.01 m/s, mu large: after 100 steps the
    /// force is the dashpot plus kt x (100 dt v).
    #[test]
    fn wall_sliding_matches_lammps_2021_unit_test() {
        let p = HookeHistoryParams {
            friction: 1000.0,
            ..bench()
        };
        let r: f64 = 1.65e-4;
        let m = 2500.0 * 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
        assert!((m - 4.7041422997e-8).abs() < 1e-17);
        // ball is body 1, wall body 2 with n from ball to wall (-z); the wall moves at
        // -0.01 x relative to the ball
        let n = -DVec3::Z;
        let v = DVec3::new(-0.01, 0.0, 0.0);
        let mut s = DVec3::ZERO;
        let mut f = force(&p, &mut s, 1e-6, n, v, m, 1e-7);
        for _ in 1..100 {
            f = force(&p, &mut s, 1e-6, n, v, m, 1e-7);
        }
        // LAMMPS's fx on the ball after 100 incrementing steps (its setup evaluation does
        // not increment): -1.6176035575e-03; the force on the wall (body 2) is the opposite
        let on_ball = -f.tangential.x;
        assert!((on_ball - (-1.6176035575e-03)).abs() < 1e-12, "{on_ball:e}");
        assert!(!f.sliding);
    }

    #[test]
    fn history_is_projected_not_rescaled() {
        let p = HookeHistoryParams {
            gamma_t: 0.0,
            friction: 1e9,
            ..bench()
        };
        let mut s = DVec3::new(1.0, 0.0, 0.0);
        let n = DVec3::new(1.0, 0.0, 1.0).normalize();
        let f = force(&p, &mut s, 1e-6, n, DVec3::ZERO, 1e-8, 1e-7);
        assert!(s.dot(n).abs() < 1e-15);
        assert!((s.length() - 0.5_f64.sqrt()).abs() < 1e-12, "shrinks");
        assert_eq!(f.tangential, s);
    }

    #[test]
    fn coulomb_cap_rescales_history_like_lammps() {
        let p = bench();
        let m = 1e-8;
        let vtr = DVec3::new(0.3, 0.0, 0.0);
        let mut s = DVec3::new(-0.1, 0.0, 0.0);
        let f = force(&p, &mut s, 1e-6, DVec3::Z, vtr, m, 1e-7);
        let cap = 0.5 * 3.0e4 * 1e-6;
        assert!(f.sliding);
        assert!((f.tangential.length() - cap).abs() < 1e-15);
        assert!(f.tangential.x < 0.0);
        // LAMMPS form on xi = -S/kt
        let kt = p.kt;
        let c = m * p.gamma_t / kt;
        let xi0 = DVec3::new(0.1 / kt, 0.0, 0.0) + vtr * 1e-7;
        let fs = -(kt * xi0 + m * p.gamma_t * vtr);
        let ratio = cap / fs.length();
        let xi1 = ratio * (xi0 + c * vtr) - c * vtr;
        assert!((-s / kt - xi1).length() < 1e-15);
    }

    #[test]
    fn no_history_and_sliding_gives_no_tangential_force() {
        let p = HookeHistoryParams { kt: 0.0, ..bench() };
        let mut s = DVec3::ZERO;
        let f = force(
            &p,
            &mut s,
            1e-9,
            DVec3::Z,
            DVec3::new(10.0, 0.0, 0.0),
            1e-8,
            1e-7,
        );
        assert!(f.sliding);
        assert_eq!(f.tangential, DVec3::ZERO);
    }

    /// The lanes give each contact the bits of the scalar law: sliding with and without
    /// history (kt = 0 and no stored spring), capped and free, in any mix over the lanes.
    #[test]
    fn force_lanes_gives_the_bits_of_force() {
        force_lanes_gives_the_bits_of_force_on::<crate::systems::lanes::F64s>();
        // and on the processor's best lanes, inside the function compiled for them
        struct Law;
        impl LaneWork for Law {
            type Output = ();
            #[inline(always)]
            fn run<L: Lanes>(self) {
                force_lanes_gives_the_bits_of_force_on::<L>();
            }
            fn one_at_a_time(self) {}
        }
        Law.on_best_lanes();
    }

    /// [`force_lanes_gives_the_bits_of_force`] on the lanes `L`.
    fn force_lanes_gives_the_bits_of_force_on<L: Lanes>() {
        let mut rng = crate::rng::SimRng::seeded(5);
        let v3 = |s: f64, rng: &mut crate::rng::SimRng| {
            DVec3::new(rng.range(-s, s), rng.range(-s, s), rng.range(-s, s))
        };
        let mut cases = [0usize; 3];
        for round in 0..400 {
            let p = HookeHistoryParams {
                kt: if round % 3 == 0 { 0.0 } else { 1.5e4 },
                ..bench()
            };
            let spring: [DVec3; LANES] = std::array::from_fn(|l| {
                if round % 3 == 0 || l == 0 {
                    DVec3::ZERO
                } else {
                    v3(0.05, &mut rng)
                }
            });
            let n: [DVec3; LANES] = std::array::from_fn(|_| v3(1.0, &mut rng).normalize());
            let v: [DVec3; LANES] = std::array::from_fn(|_| v3(0.5, &mut rng));
            let overlap: [f64; LANES] = std::array::from_fn(|_| rng.range(0.0, 2e-6));
            let m: [f64; LANES] = std::array::from_fn(|_| rng.range(1e-9, 5e-8));
            let mut lanes_spring = Vec3s::<L>::from_fn(|l| spring[l]);
            let f = force_lanes(
                &p,
                &mut lanes_spring,
                L::from_fn(|l| overlap[l]),
                Vec3s::from_fn(|l| n[l]),
                Vec3s::from_fn(|l| v[l]),
                L::from_fn(|l| m[l]),
                1e-7,
            );
            for l in 0..LANES {
                let mut s = spring[l];
                let one = force(&p, &mut s, overlap[l], n[l], v[l], m[l], 1e-7);
                assert_eq!(f.normal.to_array()[l].to_bits(), one.normal.to_bits());
                assert_eq!(
                    f.tangential.get(l).to_array().map(f64::to_bits),
                    one.tangential.to_array().map(f64::to_bits)
                );
                assert_eq!(
                    lanes_spring.get(l).to_array().map(f64::to_bits),
                    s.to_array().map(f64::to_bits)
                );
                assert_eq!(f.sliding.get(l), one.sliding);
                let history = spring[l] != DVec3::ZERO || p.kt != 0.0;
                cases[match (one.sliding, history) {
                    (false, _) => 0,
                    (true, true) => 1,
                    (true, false) => 2,
                }] += 1;
            }
        }
        assert!(cases.iter().all(|&c| c > 20), "{cases:?}");
    }

    #[test]
    fn wall_effective_mass_is_the_ball() {
        assert_eq!(effective_mass(2.0, f64::INFINITY), 2.0);
        assert_eq!(effective_mass(2.0, 2.0), 1.0);
    }
}
