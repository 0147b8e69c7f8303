//! Measurements on simulation output, kept free of simulator types so they can be
//! tested on synthetic data and reused on experimental data: stress-strain curves
//! ([`curve`]), cyclic loading ([`cycles`]), contact-normal fabric ([`fabric`]) and
//! per-layer counts and bulging ([`layers`]) — spec Section 7.

pub mod curve;
pub mod cycles;
pub mod fabric;
pub mod layers;
pub mod uniaxial;
