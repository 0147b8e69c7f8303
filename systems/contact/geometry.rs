//! Contact kinematics (spec Section 2): normal, overlap, lever arms and the relative
//! velocity at the contact point. Ball-wall contacts are the same with the wall as body 2 of
//! infinite radius, so both feed one law code path.

use glam::DVec3;

use crate::systems::lanes::{LaneMask, Lanes, Vec3s};

use crate::components::WallPlane;

/// Geometry of one contact in the current step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Kinematics {
    /// Unit normal from body 1 to body 2.
    pub normal: DVec3,
    /// `R1 + R2 - d` (or `R - distance` on a wall); negative is a gap.
    pub overlap: f64,
    /// Distance from centre 1 to the contact point, `R1 - delta/2`.
    pub arm_a: f64,
    /// Distance from centre 2 to the contact point, `R2 - delta/2` (0 for a wall).
    pub arm_b: f64,
    /// Velocity of body 2 relative to body 1 at the contact point.
    pub relative_velocity: DVec3,
}

/// Normal and overlap of a contact: the part of the kinematics with a square root and a
/// division. The force kernel computes it for a block of contacts in a first, short loop,
/// so that these long-latency operations of many contacts overlap.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Separation {
    /// Unit normal from body 1 to body 2.
    pub normal: DVec3,
    /// `R1 + R2 - d` (or `R - distance` on a wall); negative is a gap.
    pub overlap: f64,
}

/// Separation of two balls; coincident centres get the normal `+z`.
#[inline(always)]
pub fn ball_ball_separation(xa: DVec3, xb: DVec3, ra: f64, rb: f64) -> Separation {
    let d = xb - xa;
    let dist2 = d.length_squared();
    let (normal, dist) = if dist2 > 0.0 {
        let dist = dist2.sqrt();
        (d / dist, dist)
    } else {
        (DVec3::Z, 0.0)
    };
    Separation {
        normal,
        overlap: ra + rb - dist,
    }
}

/// [`ball_ball_separation`] of [`LANES`](crate::systems::lanes::LANES) pairs at once, operation for
/// operation, so each pair gets its bits: the normals and the overlaps.
#[inline(always)]
pub fn ball_ball_separations<L: Lanes>(xa: Vec3s<L>, xb: Vec3s<L>, ra: L, rb: L) -> (Vec3s<L>, L) {
    let d = xb - xa;
    let dist2 = d.length_squared();
    let apart = dist2.gt(L::splat(0.0));
    let root = dist2.sqrt();
    let z = Vec3s {
        x: L::splat(0.0),
        y: L::splat(0.0),
        z: L::splat(1.0),
    };
    let normal = apart.select3(
        Vec3s {
            x: d.x / root,
            y: d.y / root,
            z: d.z / root,
        },
        z,
    );
    let dist = apart.select(root, L::splat(0.0));
    (normal, ra + rb - dist)
}

/// Separation of a ball from a planar wall.
#[inline(always)]
pub fn ball_wall_separation(xa: DVec3, ra: f64, plane: &WallPlane) -> Separation {
    let distance = (xa - plane.point).dot(plane.normal);
    Separation {
        normal: -plane.normal,
        overlap: ra - distance,
    }
}

/// Kinematics of two balls; `ROTATION` adds the spin terms to the contact velocity.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub fn ball_ball<const ROTATION: bool>(
    xa: DVec3,
    xb: DVec3,
    ra: f64,
    rb: f64,
    va: DVec3,
    vb: DVec3,
    wa: DVec3,
    wb: DVec3,
) -> Kinematics {
    ball_ball_motion::<ROTATION>(ball_ball_separation(xa, xb, ra, rb), ra, rb, va, vb, wa, wb)
}

/// Kinematics of two balls from their separation.
#[inline(always)]
pub fn ball_ball_motion<const ROTATION: bool>(
    Separation { normal, overlap }: Separation,
    ra: f64,
    rb: f64,
    va: DVec3,
    vb: DVec3,
    wa: DVec3,
    wb: DVec3,
) -> Kinematics {
    let arm_a = ra - 0.5 * overlap;
    let arm_b = rb - 0.5 * overlap;
    let mut relative_velocity = vb - va;
    if ROTATION {
        // (w2 x (xc - x2)) - (w1 x (xc - x1)) with xc - x1 = arm_a n, xc - x2 = -arm_b n
        relative_velocity -= wb.cross(normal) * arm_b + wa.cross(normal) * arm_a;
    }
    Kinematics {
        normal,
        overlap,
        arm_a,
        arm_b,
        relative_velocity,
    }
}

/// Kinematics of a ball against a planar wall moving with `wall_velocity`.
#[inline(always)]
pub fn ball_wall<const ROTATION: bool>(
    xa: DVec3,
    ra: f64,
    va: DVec3,
    wa: DVec3,
    plane: &WallPlane,
    wall_velocity: DVec3,
) -> Kinematics {
    ball_wall_motion::<ROTATION>(
        ball_wall_separation(xa, ra, plane),
        ra,
        va,
        wa,
        wall_velocity,
    )
}

/// Kinematics of a ball against a wall from their separation.
#[inline(always)]
pub fn ball_wall_motion<const ROTATION: bool>(
    Separation { normal, overlap }: Separation,
    ra: f64,
    va: DVec3,
    wa: DVec3,
    wall_velocity: DVec3,
) -> Kinematics {
    let arm_a = ra - 0.5 * overlap;
    let mut relative_velocity = wall_velocity - va;
    if ROTATION {
        relative_velocity -= wa.cross(normal) * arm_a;
    }
    Kinematics {
        normal,
        overlap,
        arm_a,
        arm_b: 0.0,
        relative_velocity,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlap_normal_and_contact_velocity() {
        let k = ball_ball::<true>(
            DVec3::ZERO,
            DVec3::new(0.0, 0.0, 0.9),
            0.5,
            0.5,
            DVec3::ZERO,
            DVec3::new(0.0, 0.0, -1.0),
            DVec3::new(0.0, 1.0, 0.0),
            DVec3::ZERO,
        );
        assert!((k.overlap - 0.1).abs() < 1e-12);
        assert_eq!(k.normal, DVec3::Z);
        assert!((k.arm_a - 0.45).abs() < 1e-12);
        // ball 1 spins about +y: its contact point (0,0,0.45) moves with w x r = (0.45, 0, 0)
        assert!((k.relative_velocity - DVec3::new(-0.45, 0.0, -1.0)).length() < 1e-12);
    }

    #[test]
    fn wall_is_a_ball_of_infinite_radius() {
        let plane = WallPlane {
            point: DVec3::ZERO,
            normal: DVec3::Z,
        };
        let k = ball_wall::<false>(
            DVec3::new(0.0, 0.0, 0.4),
            0.5,
            DVec3::new(0.0, 0.0, -2.0),
            DVec3::ZERO,
            &plane,
            DVec3::ZERO,
        );
        assert!((k.overlap - 0.1).abs() < 1e-12);
        assert_eq!(k.normal, -DVec3::Z);
        // the ball approaches: relative velocity of the wall along n is negative
        assert!(k.relative_velocity.dot(k.normal) < 0.0);
    }

    #[test]
    fn coincident_centres_give_a_finite_normal() {
        let k = ball_ball::<false>(
            DVec3::ONE,
            DVec3::ONE,
            1.0,
            1.0,
            DVec3::ZERO,
            DVec3::ZERO,
            DVec3::ZERO,
            DVec3::ZERO,
        );
        assert!(k.normal.is_finite() && (k.overlap - 2.0).abs() < 1e-12);
    }
}
