//! Contact-normal fabric (spec Section 7; paper Section 4.1, Fig. 18).
//!
//! `phi` is the angle between a contact normal and +z. Both the six-bin histogram and
//! the 256-cell rose use equal-area cells on the unit sphere, so a uniform (isotropic)
//! fabric gives equal expected counts and can be tested with a chi-square statistic.
//!
//! A contact normal and its negative describe the same contact. The six-bin histogram
//! folds `cos phi` to `|cos phi|`, so it is symmetric by construction. The rose and the
//! plain histogram functions count each normal passed exactly once, in the orientation
//! given; [`rose_histogram_symmetric`] counts both `n` and `-n`. The fabric tensor is
//! the same for `n` and `-n`.
//!
//! Normals need not be unit length: they are normalised first. Zero or non-finite
//! vectors have no direction; the `_checked` functions return `None` for them and the
//! histogram and tensor functions skip them (compare the total count with the input
//! length to detect this).

use std::f64::consts::TAU;

/// Edges of the six equal-area bins on `|cos phi|`, from the most vertical bin down:
/// the paper's 33.6, 48.2, 60, 70.5 and 80.4 degrees.
pub const SIX_BIN_EDGES: [f64; 7] = [
    1.0,
    5.0 / 6.0,
    4.0 / 6.0,
    3.0 / 6.0,
    2.0 / 6.0,
    1.0 / 6.0,
    0.0,
];

/// Number of equal-width `cos phi` bands of the rose, over `[-1, 1]`.
pub const ROSE_BANDS: usize = 16;
/// Number of equal azimuth sectors of the rose, over `[0, 2 pi)`.
pub const ROSE_SECTORS: usize = 16;
/// Number of rose cells: `ROSE_BANDS * ROSE_SECTORS`.
pub const ROSE_CELLS: usize = ROSE_BANDS * ROSE_SECTORS;

/// `n / |n|`, scaled first so that very large or small components do not overflow;
/// `None` for a zero or non-finite vector.
fn unit(n: [f64; 3]) -> Option<[f64; 3]> {
    let scale = n.iter().fold(0.0f64, |m, c| m.max(c.abs()));
    if !(scale.is_finite() && scale > 0.0) || n.iter().any(|c| c.is_nan()) {
        return None;
    }
    let s = [n[0] / scale, n[1] / scale, n[2] / scale];
    let r = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
    Some([s[0] / r, s[1] / r, s[2] / r])
}

/// Six-bin index of a normal, `None` for a zero or non-finite vector. Bin `b` holds
/// `SIX_BIN_EDGES[b + 1] <= |cos phi| < SIX_BIN_EDGES[b]`, except that bin 0 also
/// holds `|cos phi| = 1`; so 0 is the most vertical bin and `|cos phi| = 0` is bin 5.
pub fn six_bin_index_checked(n: [f64; 3]) -> Option<usize> {
    let c = unit(n)?[2].abs().min(1.0);
    (0..6).find(|&b| c >= SIX_BIN_EDGES[b + 1])
}

/// Six-bin index of a normal known to be valid (e.g. from the contact detector); see
/// [`six_bin_index_checked`] for the bins.
///
/// # Panics
/// If `n` is zero or non-finite; use [`six_bin_index_checked`] for untrusted input.
pub fn six_bin_index(n: [f64; 3]) -> usize {
    six_bin_index_checked(n).expect("six_bin_index: zero or non-finite normal")
}

/// Counts of normals per six-bin cell (each normal once; invalid normals skipped).
pub fn six_bin_histogram(normals: impl IntoIterator<Item = [f64; 3]>) -> [u64; 6] {
    let mut h = [0u64; 6];
    for b in normals.into_iter().filter_map(six_bin_index_checked) {
        h[b] += 1;
    }
    h
}

/// Rose cell `band * 16 + sector` of a normal, `None` for a zero or non-finite vector.
/// `band = floor((cos phi + 1) * 8)` (band 15 includes `cos phi = 1`), `sector =
/// floor(azimuth / (2 pi / 16))` with the azimuth `atan2(y, x)` taken in `[0, 2 pi)`;
/// a normal along the z axis has azimuth 0.
pub fn rose_cell_checked(n: [f64; 3]) -> Option<usize> {
    let u = unit(n)?;
    let band =
        (((u[2] + 1.0) * 0.5 * ROSE_BANDS as f64).floor().max(0.0) as usize).min(ROSE_BANDS - 1);
    let mut az = if u[0] == 0.0 && u[1] == 0.0 {
        0.0
    } else {
        u[1].atan2(u[0])
    };
    if az < 0.0 {
        az += TAU;
    }
    let sector =
        ((az / (TAU / ROSE_SECTORS as f64)).floor().max(0.0) as usize).min(ROSE_SECTORS - 1);
    Some(band * ROSE_SECTORS + sector)
}

/// Rose cell of a normal known to be valid; see [`rose_cell_checked`].
///
/// # Panics
/// If `n` is zero or non-finite; use [`rose_cell_checked`] for untrusted input.
pub fn rose_cell(n: [f64; 3]) -> usize {
    rose_cell_checked(n).expect("rose_cell: zero or non-finite normal")
}

/// Counts of normals per rose cell (each normal once, as given; invalid ones skipped).
pub fn rose_histogram(normals: impl IntoIterator<Item = [f64; 3]>) -> [u64; ROSE_CELLS] {
    let mut h = [0u64; ROSE_CELLS];
    for c in normals.into_iter().filter_map(rose_cell_checked) {
        h[c] += 1;
    }
    h
}

/// Rose histogram counting both `n` and `-n` for every normal, for a picture that does
/// not depend on which body of the contact the normal points from.
pub fn rose_histogram_symmetric(normals: impl IntoIterator<Item = [f64; 3]>) -> [u64; ROSE_CELLS] {
    rose_histogram(normals.into_iter().flat_map(|n| [n, [-n[0], -n[1], -n[2]]]))
}

/// Bounds `(cos_lo, cos_hi, azimuth_lo, azimuth_hi)` of a rose cell, azimuth in rad.
///
/// # Panics
/// If `cell >= ROSE_CELLS`, like slice indexing.
pub fn rose_cell_bounds(cell: usize) -> (f64, f64, f64, f64) {
    assert!(cell < ROSE_CELLS, "rose cell {cell} out of range");
    let (band, sector) = (cell / ROSE_SECTORS, cell % ROSE_SECTORS);
    let dc = 2.0 / ROSE_BANDS as f64;
    let da = TAU / ROSE_SECTORS as f64;
    (
        -1.0 + band as f64 * dc,
        -1.0 + (band + 1) as f64 * dc,
        sector as f64 * da,
        (sector + 1) as f64 * da,
    )
}

/// Exact area of a rose cell on the unit sphere, `(cos_hi - cos_lo) * (az_hi - az_lo)`;
/// all cells equal `4 pi / 256`, which is what makes the rose comparable cell to cell.
///
/// # Panics
/// If `cell >= ROSE_CELLS`.
pub fn rose_cell_area(cell: usize) -> f64 {
    let (c0, c1, a0, a1) = rose_cell_bounds(cell);
    (c1 - c0) * (a1 - a0)
}

/// Fabric tensor: the mean of `n n^T` over the (normalised, valid) normals; its trace
/// is 1 and it is `I / 3` for an isotropic fabric. `None` if there is no valid normal.
pub fn fabric_tensor(normals: impl IntoIterator<Item = [f64; 3]>) -> Option<[[f64; 3]; 3]> {
    let mut t = [[0.0; 3]; 3];
    let mut count = 0u64;
    for u in normals.into_iter().filter_map(unit) {
        for (i, row) in t.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v += u[i] * u[j];
            }
        }
        count += 1;
    }
    if count == 0 {
        return None;
    }
    for v in t.iter_mut().flatten() {
        *v /= count as f64;
    }
    Some(t)
}

/// Deviatoric part `t - tr(t) / 3 * I`: the anisotropic part of a fabric tensor.
pub fn deviatoric(t: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mean = (t[0][0] + t[1][1] + t[2][2]) / 3.0;
    let mut d = t;
    for (i, row) in d.iter_mut().enumerate() {
        row[i] -= mean;
    }
    d
}

/// Scalar anisotropy `sqrt(3/2 * dev:dev)` of a tensor (von Mises-style norm of the
/// deviator). For a fabric tensor (trace 1) it is 0 for an isotropic fabric and 1 when
/// all normals are parallel, so it reads as a fraction of full alignment.
pub fn anisotropy(t: [[f64; 3]; 3]) -> f64 {
    let d = deviatoric(t);
    (1.5 * d.iter().flatten().map(|v| v * v).sum::<f64>()).sqrt()
}

/// Pearson chi-square statistic of `counts` against equal expected counts (the
/// isotropic hypothesis for equal-area cells), with `counts.len() - 1` degrees of
/// freedom. 0 for no cells or no counts (no evidence against uniformity).
pub fn chi_square_uniform(counts: &[u64]) -> f64 {
    let total: u64 = counts.iter().sum();
    if counts.is_empty() || total == 0 {
        return 0.0;
    }
    let expected = total as f64 / counts.len() as f64;
    counts
        .iter()
        .map(|&c| (c as f64 - expected).powi(2) / expected)
        .sum()
}

/// Upper 1 % critical value of the chi-square distribution with `dof` degrees of
/// freedom, by the Wilson–Hilferty approximation `k (1 - 2/(9k) + z sqrt(2/(9k)))^3`
/// with `z = 2.326347874` (the 99 % normal quantile); within 0.5 % of the tables for the
/// 5 and 255 degrees of freedom used here (15.09 and 310.46). 0 for `dof = 0`.
pub fn chi_square_critical_1pct(dof: usize) -> f64 {
    if dof == 0 {
        return 0.0;
    }
    const Z: f64 = 2.326347874;
    let k = dof as f64;
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + Z * a.sqrt()).powi(3)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// splitmix64: a small deterministic generator for reproducible samples.
    struct SplitMix(u64);

    impl SplitMix {
        fn next_u64(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }

        /// Uniform in [0, 1).
        fn next_f64(&mut self) -> f64 {
            (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// Uniform unit vectors on the sphere: z uniform in [-1, 1], azimuth uniform.
    fn uniform_normals(n: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut rng = SplitMix(seed);
        (0..n)
            .map(|_| {
                let z = 2.0 * rng.next_f64() - 1.0;
                let a = TAU * rng.next_f64();
                let s = (1.0 - z * z).max(0.0).sqrt();
                [s * a.cos(), s * a.sin(), z]
            })
            .collect()
    }

    #[test]
    fn edges_match_paper_angles() {
        let deg: Vec<f64> = SIX_BIN_EDGES[1..6]
            .iter()
            .map(|c| c.acos().to_degrees())
            .collect();
        for (d, p) in deg.iter().zip([33.6, 48.2, 60.0, 70.5, 80.4]) {
            assert!((d - p).abs() < 0.05, "{d} {p}");
        }
    }

    #[test]
    fn six_bin_edges_and_robustness() {
        assert_eq!(six_bin_index([0.0, 0.0, 1.0]), 0);
        assert_eq!(six_bin_index([0.0, 0.0, -1.0]), 0);
        assert_eq!(six_bin_index([1.0, 0.0, 0.0]), 5);
        assert_eq!(six_bin_index([0.0, -3.0, 0.0]), 5);
        // Non-unit input is normalised.
        assert_eq!(six_bin_index([0.0, 0.0, 1e-200]), 0);
        assert_eq!(six_bin_index([0.0, 0.0, 1e300]), 0);
        assert_eq!(six_bin_index([1e300, 1e300, 0.0]), 5);
        // Just inside each bin, from its lower edge.
        for b in 0..6 {
            let c: f64 = SIX_BIN_EDGES[b + 1] + 1e-9;
            let n = [(1.0 - c * c).sqrt(), 0.0, c];
            assert_eq!(six_bin_index(n), b, "bin {b}");
            assert_eq!(six_bin_index([-n[0], 0.0, -n[2]]), b);
        }
        assert_eq!(six_bin_index_checked([0.0; 3]), None);
        assert_eq!(six_bin_index_checked([f64::NAN, 0.0, 1.0]), None);
        assert_eq!(six_bin_index_checked([f64::INFINITY, 0.0, 1.0]), None);
        assert_eq!(rose_cell_checked([0.0; 3]), None);
    }

    #[test]
    #[should_panic]
    fn six_bin_index_panics_on_zero() {
        six_bin_index([0.0; 3]);
    }

    #[test]
    fn z_aligned_all_in_bin_zero() {
        let h = six_bin_histogram(
            vec![[0.0, 0.0, 1.0]; 50]
                .into_iter()
                .chain([[0.0, 0.0, -2.0]]),
        );
        assert_eq!(h, [51, 0, 0, 0, 0, 0]);
        let t = fabric_tensor(vec![[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]).unwrap();
        assert_eq!(t, [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]);
        assert!((anisotropy(t) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rose_cells_and_areas() {
        let total: f64 = (0..ROSE_CELLS).map(rose_cell_area).sum();
        assert!((total - 2.0 * TAU).abs() < 1e-12);
        for c in 0..ROSE_CELLS {
            assert!((rose_cell_area(c) - 2.0 * TAU / 256.0).abs() < 1e-12);
        }
        assert_eq!(rose_cell([0.0, 0.0, 1.0]), 15 * 16);
        assert_eq!(rose_cell([0.0, 0.0, -1.0]), 0);
        assert_eq!(rose_cell([1.0, 0.0, 0.0]), 8 * 16);
        assert_eq!(rose_cell([-1.0, 0.0, 0.0]), 8 * 16 + 8);
        assert_eq!(rose_cell([1.0, -1e-18, 0.0]), 8 * 16 + 15);
        assert_eq!(rose_cell([0.0, 1.0, 0.0]), 8 * 16 + 4);
        // Every cell's centre maps back to that cell.
        for c in 0..ROSE_CELLS {
            let (c0, c1, a0, a1) = rose_cell_bounds(c);
            let (z, a) = (0.5 * (c0 + c1), 0.5 * (a0 + a1));
            let s = (1.0 - z * z).sqrt();
            assert_eq!(rose_cell([s * a.cos(), s * a.sin(), z]), c);
        }
        let h = rose_histogram_symmetric([[0.0, 0.0, 1.0]]);
        assert_eq!((h[0], h[240], h.iter().sum::<u64>()), (1, 1, 2));
    }

    #[test]
    fn uniform_normals_pass_chi_square() {
        let normals = uniform_normals(100_000, 0x5EED);
        let six = six_bin_histogram(normals.iter().copied());
        let rose = rose_histogram(normals.iter().copied());
        assert_eq!(six.iter().sum::<u64>(), 100_000);
        assert_eq!(rose.iter().sum::<u64>(), 100_000);
        let x6 = chi_square_uniform(&six);
        let x256 = chi_square_uniform(&rose);
        assert!(x6 < chi_square_critical_1pct(5), "{x6}");
        assert!(x256 < chi_square_critical_1pct(255), "{x256}");
        // A fabric concentrated toward z fails both.
        let squashed: Vec<[f64; 3]> = normals.iter().map(|n| [n[0], n[1], 2.0 * n[2]]).collect();
        assert!(chi_square_uniform(&six_bin_histogram(squashed.iter().copied())) > 1e3);
        assert!(chi_square_uniform(&rose_histogram(squashed.iter().copied())) > 1e3);

        let t = fabric_tensor(normals).unwrap();
        let d = deviatoric(t);
        let norm = d.iter().flatten().map(|v| v * v).sum::<f64>().sqrt();
        assert!(norm < 0.01, "{norm}");
        assert!((t[0][0] + t[1][1] + t[2][2] - 1.0).abs() < 1e-12);
        assert!(anisotropy(t) < 0.01);
    }

    #[test]
    fn chi_square_values() {
        assert!((chi_square_critical_1pct(5) / 15.086 - 1.0).abs() < 0.005);
        assert!((chi_square_critical_1pct(255) / 310.46 - 1.0).abs() < 0.005);
        assert_eq!(chi_square_critical_1pct(0), 0.0);
        assert_eq!(chi_square_uniform(&[10, 10, 10]), 0.0);
        assert_eq!(chi_square_uniform(&[]), 0.0);
        assert_eq!(chi_square_uniform(&[0, 0]), 0.0);
        // (20-10)^2/10 + (0-10)^2/10 = 20.
        assert!((chi_square_uniform(&[20, 0]) - 20.0).abs() < 1e-12);
    }

    #[test]
    fn tensor_edge_cases() {
        assert!(fabric_tensor(Vec::<[f64; 3]>::new()).is_none());
        assert!(fabric_tensor([[0.0; 3]]).is_none());
        let t = fabric_tensor([[2.0, 0.0, 0.0], [0.0; 3]]).unwrap();
        assert_eq!(t[0][0], 1.0);
        let d = deviatoric([[1.0, 2.0, 3.0], [2.0, 4.0, 5.0], [3.0, 5.0, 7.0]]);
        assert_eq!(d, [[-3.0, 2.0, 3.0], [2.0, 0.0, 5.0], [3.0, 5.0, 3.0]]);
    }
}
