//! Several contacts at once: `f64` lanes and 3-vectors of lanes for the force kernel.
//!
//! Each operation is one IEEE operation per lane, in the order the scalar code (glam's
//! `DVec3`) performs it, and Rust never fuses a multiply and an add on its own. So a law
//! written on lanes gives each contact the bits of the scalar law, while the compiler packs
//! the lanes into vector instructions. In the Hooke kernel that cut the force time by a
//! tenth although callgrind counts 2% more instructions: four contacts' chains of dependent
//! operations run side by side (docs/performance.md, "Sixth session").

use std::ops::{Add, Div, Mul, Neg, Sub};

use glam::DVec3;

/// Contacts per group.
pub const LANES: usize = 4;

/// One `f64` per contact.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct F64s(pub [f64; LANES]);

/// One condition per contact, all bits set where true, so a select is three bit operations.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Mask(pub [u64; LANES]);

/// One 3-vector per contact, stored as three lanes (x, y, z).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DVec3s {
    /// x components.
    pub x: F64s,
    /// y components.
    pub y: F64s,
    /// z components.
    pub z: F64s,
}

#[inline(always)]
fn lanes(f: impl FnMut(usize) -> f64) -> F64s {
    F64s(std::array::from_fn(f))
}

impl F64s {
    /// The same value in every lane.
    #[inline(always)]
    pub fn splat(v: f64) -> Self {
        Self([v; LANES])
    }
    /// Lane `l` from `f(l)`.
    #[inline(always)]
    pub fn from_fn(f: impl FnMut(usize) -> f64) -> Self {
        lanes(f)
    }
    /// Square root of each lane.
    #[inline(always)]
    pub fn sqrt(self) -> Self {
        lanes(|l| self.0[l].sqrt())
    }
    /// Absolute value of each lane.
    #[inline(always)]
    pub fn abs(self) -> Self {
        lanes(|l| self.0[l].abs())
    }
    /// Where `self > rhs`.
    #[inline(always)]
    pub fn gt(self, rhs: Self) -> Mask {
        Mask(std::array::from_fn(|l| {
            if self.0[l] > rhs.0[l] { !0 } else { 0 }
        }))
    }
    /// Where `self != rhs` (IEEE: `-0.0 == 0.0`).
    #[inline(always)]
    pub fn ne(self, rhs: Self) -> Mask {
        Mask(std::array::from_fn(|l| {
            if self.0[l] != rhs.0[l] { !0 } else { 0 }
        }))
    }
}

impl Mask {
    /// Whether any lane is set.
    #[inline(always)]
    pub fn any(self) -> bool {
        self.0.iter().fold(0, |acc, m| acc | m) != 0
    }
    /// Lane `l` as a bool.
    #[inline(always)]
    pub fn get(self, l: usize) -> bool {
        self.0[l] != 0
    }
    /// Set where both are.
    #[inline(always)]
    pub fn and(self, rhs: Self) -> Self {
        Self(std::array::from_fn(|l| self.0[l] & rhs.0[l]))
    }
    /// Set where either is.
    #[inline(always)]
    pub fn or(self, rhs: Self) -> Self {
        Self(std::array::from_fn(|l| self.0[l] | rhs.0[l]))
    }
    /// `yes` where set, `no` elsewhere, bit for bit.
    #[inline(always)]
    pub fn select(self, yes: F64s, no: F64s) -> F64s {
        lanes(|l| {
            f64::from_bits((yes.0[l].to_bits() & self.0[l]) | (no.0[l].to_bits() & !self.0[l]))
        })
    }
    /// [`Mask::select`] on each component.
    #[inline(always)]
    pub fn select3(self, yes: DVec3s, no: DVec3s) -> DVec3s {
        DVec3s {
            x: self.select(yes.x, no.x),
            y: self.select(yes.y, no.y),
            z: self.select(yes.z, no.z),
        }
    }
}

macro_rules! lane_op {
    ($trait:ident, $fn:ident, $op:tt) => {
        impl $trait for F64s {
            type Output = Self;
            #[inline(always)]
            fn $fn(self, rhs: Self) -> Self {
                lanes(|l| self.0[l] $op rhs.0[l])
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);
lane_op!(Div, div, /);

impl Neg for F64s {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        lanes(|l| -self.0[l])
    }
}

impl DVec3s {
    /// Zero in every lane.
    pub const ZERO: Self = Self {
        x: F64s([0.0; LANES]),
        y: F64s([0.0; LANES]),
        z: F64s([0.0; LANES]),
    };
    /// Lane `l` from `f(l)`: the gather from the columns.
    #[inline(always)]
    pub fn from_fn(mut f: impl FnMut(usize) -> DVec3) -> Self {
        let v: [DVec3; LANES] = std::array::from_fn(&mut f);
        Self {
            x: lanes(|l| v[l].x),
            y: lanes(|l| v[l].y),
            z: lanes(|l| v[l].z),
        }
    }
    /// Lane `l` as a `DVec3`: the scatter to the columns.
    #[inline(always)]
    pub fn get(&self, l: usize) -> DVec3 {
        DVec3::new(self.x.0[l], self.y.0[l], self.z.0[l])
    }
    /// `DVec3::dot`: `(x x') + (y y') + (z z')`.
    #[inline(always)]
    pub fn dot(self, rhs: Self) -> F64s {
        (self.x * rhs.x) + (self.y * rhs.y) + (self.z * rhs.z)
    }
    /// `DVec3::length_squared`.
    #[inline(always)]
    pub fn length_squared(self) -> F64s {
        self.dot(self)
    }
    /// `DVec3::cross`, term for term.
    #[inline(always)]
    pub fn cross(self, rhs: Self) -> Self {
        Self {
            x: self.y * rhs.z - rhs.y * self.z,
            y: self.z * rhs.x - rhs.z * self.x,
            z: self.x * rhs.y - rhs.x * self.y,
        }
    }
    /// Where the vector is not zero (`DVec3 != DVec3::ZERO`).
    #[inline(always)]
    pub fn ne_zero(self) -> Mask {
        let zero = F64s::splat(0.0);
        self.x.ne(zero).or(self.y.ne(zero)).or(self.z.ne(zero))
    }
}

impl Add for DVec3s {
    type Output = Self;
    #[inline(always)]
    fn add(self, rhs: Self) -> Self {
        Self {
            x: self.x + rhs.x,
            y: self.y + rhs.y,
            z: self.z + rhs.z,
        }
    }
}

impl Sub for DVec3s {
    type Output = Self;
    #[inline(always)]
    fn sub(self, rhs: Self) -> Self {
        Self {
            x: self.x - rhs.x,
            y: self.y - rhs.y,
            z: self.z - rhs.z,
        }
    }
}

/// `f64 * DVec3` per lane: each component times the lane's scalar.
impl Mul<DVec3s> for F64s {
    type Output = DVec3s;
    #[inline(always)]
    fn mul(self, rhs: DVec3s) -> DVec3s {
        DVec3s {
            x: self * rhs.x,
            y: self * rhs.y,
            z: self * rhs.z,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SimRng;

    fn v3(rng: &mut SimRng) -> DVec3 {
        DVec3::new(
            rng.range(-3.0, 3.0),
            rng.range(-3.0, 3.0),
            rng.range(-3.0, 3.0),
        )
    }

    /// Every operation gives each lane the bits of glam's scalar operation.
    #[test]
    fn lanes_give_the_bits_of_dvec3() {
        let mut rng = SimRng::seeded(11);
        for _ in 0..200 {
            let a: [DVec3; LANES] = std::array::from_fn(|_| v3(&mut rng));
            let b: [DVec3; LANES] = std::array::from_fn(|_| v3(&mut rng));
            let s: [f64; LANES] = std::array::from_fn(|_| rng.range(-2.0, 2.0));
            let (va, vb, vs) = (
                DVec3s::from_fn(|l| a[l]),
                DVec3s::from_fn(|l| b[l]),
                F64s(s),
            );
            let dot = va.dot(vb);
            let cross = va.cross(vb);
            let scaled = vs * va - vb + va;
            let q = vs.abs().sqrt() / va.x;
            let pick = vs.gt(F64s::splat(0.0)).select3(va, vb);
            for l in 0..LANES {
                assert_eq!(dot.0[l].to_bits(), a[l].dot(b[l]).to_bits());
                assert_eq!(cross.get(l), a[l].cross(b[l]));
                assert_eq!(scaled.get(l), s[l] * a[l] - b[l] + a[l]);
                assert_eq!(q.0[l].to_bits(), (s[l].abs().sqrt() / a[l].x).to_bits());
                assert_eq!(pick.get(l), if s[l] > 0.0 { a[l] } else { b[l] });
            }
        }
        let z = DVec3s::from_fn(|l| {
            if l == 1 {
                DVec3::new(0.0, -0.0, 1e-300)
            } else {
                DVec3::new(-0.0, 0.0, 0.0)
            }
        });
        assert_eq!(
            z.ne_zero(),
            Mask(std::array::from_fn(|l| if l == 1 { !0 } else { 0 }))
        );
        assert!(z.ne_zero().any() && !Mask([0; LANES]).any());
    }
}
