//! Shear force update shared by every law (spec Sections 2 and 4).
//!
//! The stored shear force is first turned onto the new tangent plane (projection, then
//! rescaled to keep its magnitude, as PFC's rigid rotation does), then the increment
//! `-ks d_us` is added. Bonded contacts resist shear up to `S_F`; past it the bond breaks and
//! the contact continues with Coulomb friction (both forces vanish if it was in tension).

use glam::DVec3;

use crate::components::{ContactState, flags};

/// Turns a stored shear force onto the tangent plane of normal `n`, keeping its magnitude.
#[inline]
pub fn rotate_onto_plane(fs: DVec3, n: DVec3) -> DVec3 {
    let before = fs.length_squared();
    if before == 0.0 {
        return fs;
    }
    let projected = fs - fs.dot(n) * n;
    let after = projected.length_squared();
    if after > 0.0 {
        projected * (before / after).sqrt()
    } else {
        DVec3::ZERO
    }
}

/// Updates the shear force with the displacement increment `d_us` (tangential).
///
/// `fn_` may be changed (a shear break in tension zeroes it). Returns whether the bond broke.
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn update(
    fs: &mut DVec3,
    fn_: &mut f64,
    state: &mut ContactState,
    ks: f64,
    n: DVec3,
    increment: DVec3,
    friction: f64,
    shear_strength: f64,
) -> bool {
    let mut f = rotate_onto_plane(*fs, n) - ks * increment;
    let mut broke = false;
    if state.has(flags::BONDED) {
        if f.length_squared() > shear_strength * shear_strength {
            state.flags = (state.flags & !flags::BONDED) | flags::BROKEN;
            broke = true;
            if *fn_ < 0.0 {
                *fn_ = 0.0;
                f = DVec3::ZERO;
            }
        } else {
            *fs = f;
            return false;
        }
    }
    let limit = friction * fn_.max(0.0);
    let mag2 = f.length_squared();
    let sliding = mag2 > limit * limit;
    if sliding {
        let mag = mag2.sqrt();
        f *= limit / mag;
    }
    state.set_sliding(sliding);
    *fs = f;
    broke
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_keeps_magnitude_and_removes_normal_part() {
        let fs = DVec3::new(3.0, 0.0, 0.0);
        let n = DVec3::new(1.0, 0.0, 1.0).normalize();
        let r = rotate_onto_plane(fs, n);
        assert!(r.dot(n).abs() < 1e-12);
        assert!((r.length() - 3.0).abs() < 1e-12);
    }

    #[test]
    fn coulomb_cap() {
        let mut s = ContactState::default();
        let mut fs = DVec3::ZERO;
        let mut fn_ = 1.0;
        update(
            &mut fs,
            &mut fn_,
            &mut s,
            10.0,
            DVec3::Z,
            DVec3::new(1.0, 0.0, 0.0),
            0.5,
            0.0,
        );
        assert!((fs.length() - 0.5).abs() < 1e-12);
        assert!(fs.x < 0.0, "shear force opposes the relative displacement");
        assert!(s.has(flags::SLIDING));
    }
}
