//! Plain-text ball lists, `x y z r` per line in metres: the common ground with other codes
//! (LAMMPS dumps, YADE exports, packing generators).
//!
//! Fields are separated by whitespace; blank lines and lines whose first non-blank
//! character is `#` are ignored. Numbers are written with 17 significant digits, so a
//! written list reads back to the same bits.

use std::path::Path;

use glam::DVec3;

use super::{SampleError, SampleErrorKind};

/// Reads a ball list: `(centre, radius)` per ball in file order. Errors name the file and
/// the line (wrong number of fields, a field that is not a number or not finite, a radius
/// that is not positive).
pub fn read_xyzr(path: &Path) -> Result<Vec<(DVec3, f64)>, SampleError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| SampleError::new(path, SampleErrorKind::Io(e)))?;
    parse_xyzr(&text)
        .map_err(|(line, reason)| SampleError::new(path, SampleErrorKind::Line { line, reason }))
}

/// Parses ball-list text; an error is `(1-based line number, reason)`.
pub fn parse_xyzr(text: &str) -> Result<Vec<(DVec3, f64)>, (usize, String)> {
    const NAMES: [&str; 4] = ["x", "y", "z", "r"];
    let mut balls = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let lineno = i + 1;
        let t = line.trim();
        if t.is_empty() || t.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = t.split_whitespace().collect();
        if fields.len() != 4 {
            return Err((
                lineno,
                format!("{} fields, expected 4 (x y z r)", fields.len()),
            ));
        }
        let mut v = [0.0_f64; 4];
        for (k, f) in fields.iter().enumerate() {
            let x: f64 = f
                .parse()
                .map_err(|_| (lineno, format!("{} = {f:?} is not a number", NAMES[k])))?;
            if !x.is_finite() {
                return Err((lineno, format!("{} = {f:?} is not finite", NAMES[k])));
            }
            v[k] = x;
        }
        if v[3] <= 0.0 {
            return Err((lineno, format!("radius {} is not positive", fields[3])));
        }
        balls.push((DVec3::new(v[0], v[1], v[2]), v[3]));
    }
    Ok(balls)
}

/// Writes a ball list atomically: `header_comment` as `#` lines (none if empty), then
/// `x y z r` per ball with 17 significant digits (`{:.16e}`), exact on reading back.
pub fn write_xyzr(
    path: &Path,
    balls: &[(DVec3, f64)],
    header_comment: &str,
) -> Result<(), SampleError> {
    use std::fmt::Write;
    let mut out = String::with_capacity(96 * balls.len() + header_comment.len() + 16);
    for line in header_comment.lines() {
        out.push_str("# ");
        out.push_str(line);
        out.push('\n');
    }
    for (c, r) in balls {
        // writing to a String cannot fail
        let _ = writeln!(out, "{:.16e} {:.16e} {:.16e} {:.16e}", c.x, c.y, c.z, r);
    }
    crate::systems::output::atomic::write(path, out.as_bytes())
        .map_err(|e| SampleError::new(path, SampleErrorKind::Io(e)))
}
