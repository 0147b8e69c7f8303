//! ParaView output as VTK XML UnstructuredGrid files (`.vtu`) plus a `.pvd`
//! collection that strings them into a time series.
//!
//! Written by hand with ASCII data arrays: no dependency, trivially
//! inspectable, and exact, because every `f64` is printed with Rust's
//! shortest round-trip formatting (`{:?}`), so reading a value back gives the
//! identical bits. Balls are points with one vertex cell each; contacts are
//! line cells between ball centres.
//!
//! All writers go through a temporary file in the target's directory and an
//! atomic rename, so ParaView (or a crash) never sees a half-written file.
//! Non-finite values are rejected: VTK's ASCII parser cannot read `NaN` or
//! `inf`, and a file ParaView refuses hides the whole frame.
//!
//! [`read_vtu`] and [`read_pvd`] parse back exactly what this module writes,
//! for verification; they are not general VTK readers.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;

/// VTK cell type id of a single-point cell (one per ball).
pub const VTK_VERTEX: u8 = 1;
/// VTK cell type id of a two-point line cell (one per contact).
pub const VTK_LINE: u8 = 3;

/// One named per-point or per-cell attribute, borrowed from the caller so
/// that writing a frame copies nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DataArray<'a> {
    /// One `f64` per tuple (e.g. radius, normal force magnitude).
    Scalar {
        /// Array name shown in ParaView.
        name: &'a str,
        /// One value per point/cell.
        values: &'a [f64],
    },
    /// Three `f64` per tuple (e.g. velocity, displacement).
    Vector {
        /// Array name shown in ParaView.
        name: &'a str,
        /// One vector per point/cell.
        values: &'a [[f64; 3]],
    },
    /// One `i32` per tuple (e.g. ids, bonded/yielded flags).
    Int {
        /// Array name shown in ParaView.
        name: &'a str,
        /// One value per point/cell.
        values: &'a [i32],
    },
}

impl DataArray<'_> {
    /// The array's name.
    pub fn name(&self) -> &str {
        match self {
            DataArray::Scalar { name, .. }
            | DataArray::Vector { name, .. }
            | DataArray::Int { name, .. } => name,
        }
    }

    /// Number of tuples (points or cells covered).
    pub fn len(&self) -> usize {
        match self {
            DataArray::Scalar { values, .. } => values.len(),
            DataArray::Vector { values, .. } => values.len(),
            DataArray::Int { values, .. } => values.len(),
        }
    }

    /// True if the array holds no tuples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Components per tuple: 1 or 3.
    pub fn components(&self) -> usize {
        match self {
            DataArray::Vector { .. } => 3,
            _ => 1,
        }
    }

    fn vtk_type(&self) -> &'static str {
        match self {
            DataArray::Int { .. } => "Int32",
            _ => "Float64",
        }
    }
}

/// Balls as a point cloud: one vertex cell per position, with per-point data.
#[derive(Debug, Clone, PartialEq)]
pub struct PointCloud<'a> {
    /// Ball centres.
    pub positions: &'a [[f64; 3]],
    /// Per-ball attributes; each must have `positions.len()` tuples.
    pub point_data: Vec<DataArray<'a>>,
}

/// Contacts as line cells between points, with per-line data.
#[derive(Debug, Clone, PartialEq)]
pub struct LineCells<'a> {
    /// Line end points (typically all ball centres).
    pub points: &'a [[f64; 3]],
    /// Index pairs into `points`, one per contact.
    pub lines: &'a [[u32; 2]],
    /// Per-contact attributes; each must have `lines.len()` tuples.
    pub cell_data: Vec<DataArray<'a>>,
}

/// One frame of a `.pvd` time series.
#[derive(Debug, Clone, PartialEq)]
pub struct PvdEntry {
    /// Simulation time of the frame.
    pub time: f64,
    /// The frame's file, relative to the `.pvd` (ParaView resolves it so).
    pub file: String,
}

/// What [`read_vtu`] found in a file written by this module.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct VtuContents {
    /// Point coordinates.
    pub points: Vec<[f64; 3]>,
    /// Cell point indices, all cells concatenated.
    pub connectivity: Vec<i64>,
    /// End offset of each cell in `connectivity`.
    pub offsets: Vec<i64>,
    /// VTK cell type per cell ([`VTK_VERTEX`], [`VTK_LINE`]).
    pub types: Vec<u8>,
    /// `(name, components, values)` of each point array, values flattened
    /// tuple by tuple (integers converted to `f64`, exact for `i32`).
    pub point_arrays: Vec<(String, usize, Vec<f64>)>,
    /// `(name, components, values)` of each cell array, as `point_arrays`.
    pub cell_arrays: Vec<(String, usize, Vec<f64>)>,
}

/// Writes balls as a `.vtu` of vertex cells (atomically). Arrays whose
/// length differs from the point count, and non-finite values, are
/// `InvalidInput` errors naming the array.
pub fn write_points_vtu(path: &Path, cloud: &PointCloud) -> io::Result<()> {
    let n = cloud.positions.len();
    check_finite_vectors("Points", cloud.positions)?;
    check_arrays("point", &cloud.point_data, n, "points")?;
    atomic_write(path, |w| {
        write_vtu_body(
            w,
            cloud.positions,
            n,
            &cloud.point_data,
            &[],
            |w| write_ints(w, 0..n as i64),
            |w| write_ints(w, 1..=n as i64),
            |w| write_ints(w, std::iter::repeat_n(i64::from(VTK_VERTEX), n)),
        )
    })
}

/// Writes contacts as a `.vtu` of line cells (atomically). Arrays whose
/// length differs from the line count, indices past the point list, and
/// non-finite values are `InvalidInput` errors.
pub fn write_lines_vtu(path: &Path, cells: &LineCells) -> io::Result<()> {
    let m = cells.lines.len();
    let np = cells.points.len();
    check_finite_vectors("Points", cells.points)?;
    if let Some((i, l)) = cells
        .lines
        .iter()
        .enumerate()
        .find(|(_, l)| l[0] as usize >= np || l[1] as usize >= np)
    {
        return Err(invalid_input(format!(
            "line {i} refers to point {:?}, but there are only {np} points",
            l
        )));
    }
    check_arrays("cell", &cells.cell_data, m, "lines")?;
    atomic_write(path, |w| {
        write_vtu_body(
            w,
            cells.points,
            m,
            &[],
            &cells.cell_data,
            |w| {
                write_ints(
                    w,
                    cells
                        .lines
                        .iter()
                        .flat_map(|l| [i64::from(l[0]), i64::from(l[1])]),
                )
            },
            |w| write_ints(w, (1..=m as i64).map(|k| 2 * k)),
            |w| write_ints(w, std::iter::repeat_n(i64::from(VTK_LINE), m)),
        )
    })
}

/// Writes a `.pvd` collection listing `entries` in the given order
/// (atomically). Every entry gets `part="0"`: keep balls and contacts in
/// separate collections so ParaView shows them as separate sources.
pub fn write_pvd(path: &Path, entries: &[PvdEntry]) -> io::Result<()> {
    if let Some(e) = entries.iter().find(|e| !e.time.is_finite()) {
        return Err(invalid_input(format!(
            "pvd entry {:?} has non-finite time {}",
            e.file, e.time
        )));
    }
    atomic_write(path, |w| {
        writeln!(w, "<?xml version=\"1.0\"?>")?;
        writeln!(
            w,
            "<VTKFile type=\"Collection\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">"
        )?;
        writeln!(w, "  <Collection>")?;
        for e in entries {
            writeln!(
                w,
                "    <DataSet timestep=\"{:?}\" group=\"\" part=\"0\" file=\"{}\"/>",
                e.time,
                escape(&e.file)
            )?;
        }
        writeln!(w, "  </Collection>")?;
        writeln!(w, "</VTKFile>")
    })
}

/// Reads back a `.vtu` written by this module, for verification. Checks
/// that the arrays agree with the piece's NumberOfPoints/NumberOfCells.
pub fn read_vtu(path: &Path) -> io::Result<VtuContents> {
    let text = std::fs::read_to_string(path)?;
    parse_vtu(&text).map_err(|m| invalid_data(format!("{}: {m}", path.display())))
}

/// Reads back a `.pvd` written by [`write_pvd`], for verification.
pub fn read_pvd(path: &Path) -> io::Result<Vec<PvdEntry>> {
    let text = std::fs::read_to_string(path)?;
    parse_pvd(&text).map_err(|m| invalid_data(format!("{}: {m}", path.display())))
}

// ---------------------------------------------------------------- writing

fn invalid_input(msg: String) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, msg)
}

fn invalid_data(msg: String) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidData, msg)
}

fn check_finite_vectors(name: &str, values: &[[f64; 3]]) -> io::Result<()> {
    match values.iter().position(|v| v.iter().any(|c| !c.is_finite())) {
        Some(i) => Err(invalid_input(format!(
            "array {name:?} has a non-finite value at tuple {i}: {:?}",
            values[i]
        ))),
        None => Ok(()),
    }
}

fn check_arrays(kind: &str, arrays: &[DataArray], expected: usize, what: &str) -> io::Result<()> {
    for a in arrays {
        if a.len() != expected {
            return Err(invalid_input(format!(
                "{kind} data array {:?} has {} tuples, expected {expected} ({what})",
                a.name(),
                a.len()
            )));
        }
        match a {
            DataArray::Scalar { name, values } => {
                if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                    return Err(invalid_input(format!(
                        "array {name:?} has a non-finite value at tuple {i}: {}",
                        values[i]
                    )));
                }
            }
            DataArray::Vector { name, values } => check_finite_vectors(name, values)?,
            DataArray::Int { .. } => {}
        }
    }
    Ok(())
}

/// Writes the whole UnstructuredGrid document; the cell arrays come from
/// closures so that vertex and line files share the layout.
#[allow(clippy::too_many_arguments)]
fn write_vtu_body<W: Write>(
    w: &mut W,
    points: &[[f64; 3]],
    num_cells: usize,
    point_data: &[DataArray],
    cell_data: &[DataArray],
    connectivity: impl FnOnce(&mut W) -> io::Result<()>,
    offsets: impl FnOnce(&mut W) -> io::Result<()>,
    types: impl FnOnce(&mut W) -> io::Result<()>,
) -> io::Result<()> {
    writeln!(w, "<?xml version=\"1.0\"?>")?;
    writeln!(
        w,
        "<VTKFile type=\"UnstructuredGrid\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">"
    )?;
    writeln!(w, "  <UnstructuredGrid>")?;
    writeln!(
        w,
        "    <Piece NumberOfPoints=\"{}\" NumberOfCells=\"{num_cells}\">",
        points.len()
    )?;
    for (section, arrays) in [("PointData", point_data), ("CellData", cell_data)] {
        writeln!(w, "      <{section}>")?;
        for a in arrays {
            writeln!(
                w,
                "        <DataArray type=\"{}\" Name=\"{}\" NumberOfComponents=\"{}\" format=\"ascii\">",
                a.vtk_type(),
                escape(a.name()),
                a.components()
            )?;
            match a {
                DataArray::Scalar { values, .. } => write_floats(w, values.iter().copied(), 6)?,
                DataArray::Vector { values, .. } => {
                    write_floats(w, values.iter().flatten().copied(), 3)?
                }
                DataArray::Int { values, .. } => {
                    write_ints(w, values.iter().map(|&v| i64::from(v)))?
                }
            }
            writeln!(w, "        </DataArray>")?;
        }
        writeln!(w, "      </{section}>")?;
    }
    writeln!(w, "      <Points>")?;
    writeln!(
        w,
        "        <DataArray type=\"Float64\" Name=\"Points\" NumberOfComponents=\"3\" format=\"ascii\">"
    )?;
    write_floats(w, points.iter().flatten().copied(), 3)?;
    writeln!(w, "        </DataArray>")?;
    writeln!(w, "      </Points>")?;
    writeln!(w, "      <Cells>")?;
    writeln!(
        w,
        "        <DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">"
    )?;
    connectivity(w)?;
    writeln!(w, "        </DataArray>")?;
    writeln!(
        w,
        "        <DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">"
    )?;
    offsets(w)?;
    writeln!(w, "        </DataArray>")?;
    writeln!(
        w,
        "        <DataArray type=\"UInt8\" Name=\"types\" format=\"ascii\">"
    )?;
    types(w)?;
    writeln!(w, "        </DataArray>")?;
    writeln!(w, "      </Cells>")?;
    writeln!(w, "    </Piece>")?;
    writeln!(w, "  </UnstructuredGrid>")?;
    writeln!(w, "</VTKFile>")
}

/// Shortest round-trip text, `per_line` values to a line.
fn write_floats<W: Write>(
    w: &mut W,
    values: impl Iterator<Item = f64>,
    per_line: usize,
) -> io::Result<()> {
    let mut k = 0;
    for v in values {
        if k == 0 {
            w.write_all(b"          ")?;
        } else {
            w.write_all(b" ")?;
        }
        write!(w, "{v:?}")?;
        k += 1;
        if k == per_line {
            w.write_all(b"\n")?;
            k = 0;
        }
    }
    if k != 0 {
        w.write_all(b"\n")?;
    }
    Ok(())
}

fn write_ints<W: Write>(w: &mut W, values: impl Iterator<Item = i64>) -> io::Result<()> {
    let mut k = 0;
    for v in values {
        if k == 0 {
            w.write_all(b"          ")?;
        } else {
            w.write_all(b" ")?;
        }
        write!(w, "{v}")?;
        k += 1;
        if k == 12 {
            w.write_all(b"\n")?;
            k = 0;
        }
    }
    if k != 0 {
        w.write_all(b"\n")?;
    }
    Ok(())
}

/// XML attribute escaping, so any array name or file name is safe.
fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            _ => out.push(c),
        }
    }
    out
}

/// Atomic, streamed writes are the output module's own.
fn atomic_write(
    path: &Path,
    body: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>,
) -> io::Result<()> {
    super::atomic::write_with(path, body)
}

// ---------------------------------------------------------------- reading

/// A start (or empty-element) tag with its attributes.
struct Tag<'t> {
    name: &'t str,
    attrs: Vec<(&'t str, String)>,
    self_closing: bool,
}

impl Tag<'_> {
    fn attr(&self, key: &str) -> Option<&str> {
        self.attrs
            .iter()
            .find(|(k, _)| *k == key)
            .map(|(_, v)| v.as_str())
    }
}

enum Event<'t> {
    Open(Tag<'t>),
    Close(&'t str),
    Text(&'t str),
}

/// Splits the document into tags and text; skips `<?...?>` and comments.
fn events(text: &str) -> Result<Vec<Event<'_>>, String> {
    let mut out = Vec::new();
    let mut rest = text;
    while !rest.is_empty() {
        match rest.find('<') {
            None => {
                out.push(Event::Text(rest));
                break;
            }
            Some(i) => {
                if i > 0 {
                    out.push(Event::Text(&rest[..i]));
                }
                rest = &rest[i..];
            }
        }
        if let Some(r) = rest.strip_prefix("<!--") {
            let end = r.find("-->").ok_or("unterminated comment")?;
            rest = &r[end + 3..];
            continue;
        }
        let end = rest.find('>').ok_or("unterminated tag")?;
        let inner = &rest[1..end];
        rest = &rest[end + 1..];
        if inner.starts_with('?') {
            continue;
        }
        if let Some(name) = inner.strip_prefix('/') {
            out.push(Event::Close(name.trim()));
            continue;
        }
        let (inner, self_closing) = match inner.strip_suffix('/') {
            Some(s) => (s, true),
            None => (inner, false),
        };
        out.push(Event::Open(parse_tag(inner, self_closing)?));
    }
    Ok(out)
}

fn parse_tag(inner: &str, self_closing: bool) -> Result<Tag<'_>, String> {
    let inner = inner.trim();
    let name_end = inner.find(char::is_whitespace).unwrap_or(inner.len());
    let name = &inner[..name_end];
    let mut rest = inner[name_end..].trim_start();
    let mut attrs = Vec::new();
    while !rest.is_empty() {
        let eq = rest
            .find('=')
            .ok_or_else(|| format!("attribute without value in <{name}>"))?;
        let key = rest[..eq].trim();
        let after = rest[eq + 1..].trim_start();
        let quote = after
            .chars()
            .next()
            .filter(|c| *c == '"' || *c == '\'')
            .ok_or_else(|| format!("unquoted attribute {key} in <{name}>"))?;
        let close = after[1..]
            .find(quote)
            .ok_or_else(|| format!("unterminated attribute {key} in <{name}>"))?;
        attrs.push((key, unescape(&after[1..1 + close])));
        rest = after[close + 2..].trim_start();
    }
    Ok(Tag {
        name,
        attrs,
        self_closing,
    })
}

fn unescape(s: &str) -> String {
    s.replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&apos;", "'")
        .replace("&amp;", "&")
}

/// A parsed `<DataArray>`: name, components, and values in the widest type
/// that keeps them exact.
struct RawArray {
    name: String,
    components: usize,
    values: Values,
}

enum Values {
    Float(Vec<f64>),
    Int(Vec<i64>),
}

impl Values {
    fn len(&self) -> usize {
        match self {
            Values::Float(v) => v.len(),
            Values::Int(v) => v.len(),
        }
    }

    fn into_f64(self) -> Vec<f64> {
        match self {
            Values::Float(v) => v,
            Values::Int(v) => v.into_iter().map(|x| x as f64).collect(),
        }
    }

    fn into_i64(self, what: &str) -> Result<Vec<i64>, String> {
        match self {
            Values::Int(v) => Ok(v),
            Values::Float(_) => Err(format!("{what} must be an integer array")),
        }
    }
}

fn parse_array(tag: &Tag, text: &str) -> Result<RawArray, String> {
    let name = tag.attr("Name").unwrap_or("").to_string();
    if let Some(f) = tag.attr("format")
        && f != "ascii"
    {
        return Err(format!(
            "array {name:?} has format {f:?}; only ascii is supported"
        ));
    }
    let components = match tag.attr("NumberOfComponents") {
        Some(c) => c
            .parse::<usize>()
            .ok()
            .filter(|&c| c > 0)
            .ok_or_else(|| format!("array {name:?} has bad NumberOfComponents {c:?}"))?,
        None => 1,
    };
    let ty = tag
        .attr("type")
        .ok_or_else(|| format!("array {name:?} has no type"))?;
    let words = text.split_ascii_whitespace();
    let values = match ty {
        "Float32" | "Float64" => Values::Float(
            words
                .map(|w| {
                    w.parse::<f64>()
                        .map_err(|_| format!("array {name:?}: bad number {w:?}"))
                })
                .collect::<Result<_, _>>()?,
        ),
        "Int8" | "Int16" | "Int32" | "Int64" | "UInt8" | "UInt16" | "UInt32" | "UInt64" => {
            Values::Int(
                words
                    .map(|w| {
                        w.parse::<i64>()
                            .map_err(|_| format!("array {name:?}: bad integer {w:?}"))
                    })
                    .collect::<Result<_, _>>()?,
            )
        }
        other => return Err(format!("array {name:?} has unsupported type {other:?}")),
    };
    if values.len() % components != 0 {
        return Err(format!(
            "array {name:?} has {} values, not a multiple of {components} components",
            values.len()
        ));
    }
    Ok(RawArray {
        name,
        components,
        values,
    })
}

fn parse_count(tag: &Tag, key: &str) -> Result<usize, String> {
    tag.attr(key)
        .ok_or_else(|| format!("<Piece> lacks {key}"))?
        .parse()
        .map_err(|_| format!("<Piece> has bad {key}"))
}

fn parse_vtu(text: &str) -> Result<VtuContents, String> {
    let evs = events(text)?;
    let mut out = VtuContents::default();
    let mut stack: Vec<&str> = Vec::new();
    let mut counts: Option<(usize, usize)> = None;
    let mut seen_root = false;
    let mut i = 0;
    while i < evs.len() {
        match &evs[i] {
            Event::Text(_) => {}
            Event::Close(name) => match stack.pop() {
                Some(open) if open == *name => {}
                other => return Err(format!("</{name}> closes {other:?}")),
            },
            Event::Open(tag) if tag.name == "DataArray" => {
                // Collect the text up to the matching close tag.
                let mut body = String::new();
                if !tag.self_closing {
                    loop {
                        i += 1;
                        match evs.get(i) {
                            Some(Event::Text(t)) => body.push_str(t),
                            Some(Event::Close("DataArray")) => break,
                            _ => return Err("unterminated <DataArray>".to_string()),
                        }
                    }
                }
                let arr = parse_array(tag, &body)?;
                match stack.last().copied() {
                    Some("PointData") => {
                        out.point_arrays
                            .push((arr.name, arr.components, arr.values.into_f64()))
                    }
                    Some("CellData") => {
                        out.cell_arrays
                            .push((arr.name, arr.components, arr.values.into_f64()))
                    }
                    Some("Points") => {
                        if arr.components != 3 {
                            return Err("Points must have 3 components".to_string());
                        }
                        out.points = arr
                            .values
                            .into_f64()
                            .chunks_exact(3)
                            .map(|c| [c[0], c[1], c[2]])
                            .collect();
                    }
                    Some("Cells") => match arr.name.as_str() {
                        "connectivity" => out.connectivity = arr.values.into_i64("connectivity")?,
                        "offsets" => out.offsets = arr.values.into_i64("offsets")?,
                        "types" => {
                            out.types = arr
                                .values
                                .into_i64("types")?
                                .into_iter()
                                .map(|t| {
                                    u8::try_from(t)
                                        .map_err(|_| format!("cell type {t} out of range"))
                                })
                                .collect::<Result<_, _>>()?
                        }
                        other => return Err(format!("unexpected Cells array {other:?}")),
                    },
                    other => return Err(format!("<DataArray> inside {other:?}")),
                }
            }
            Event::Open(tag) => {
                if tag.name == "VTKFile" {
                    if tag.attr("type") != Some("UnstructuredGrid") {
                        return Err(format!(
                            "VTKFile type is {:?}, not UnstructuredGrid",
                            tag.attr("type")
                        ));
                    }
                    seen_root = true;
                }
                if tag.name == "Piece" {
                    if counts.is_some() {
                        return Err("more than one <Piece>".to_string());
                    }
                    counts = Some((
                        parse_count(tag, "NumberOfPoints")?,
                        parse_count(tag, "NumberOfCells")?,
                    ));
                }
                if !tag.self_closing {
                    stack.push(tag.name);
                }
            }
        }
        i += 1;
    }
    if !stack.is_empty() {
        return Err(format!("unclosed elements {stack:?}"));
    }
    if !seen_root {
        return Err("no <VTKFile> element".to_string());
    }
    let (np, nc) = counts.ok_or("no <Piece> element")?;
    if out.points.len() != np {
        return Err(format!(
            "{} points, NumberOfPoints says {np}",
            out.points.len()
        ));
    }
    if out.offsets.len() != nc || out.types.len() != nc {
        return Err(format!(
            "{} offsets and {} types, NumberOfCells says {nc}",
            out.offsets.len(),
            out.types.len()
        ));
    }
    if out.offsets.last().copied().unwrap_or(0) != out.connectivity.len() as i64 {
        return Err("last offset does not match connectivity length".to_string());
    }
    for (kind, arrays, n) in [
        ("point", &out.point_arrays, np),
        ("cell", &out.cell_arrays, nc),
    ] {
        for (name, comps, values) in arrays {
            if values.len() != n * comps {
                return Err(format!(
                    "{kind} array {name:?} has {} values, expected {}",
                    values.len(),
                    n * comps
                ));
            }
        }
    }
    Ok(out)
}

fn parse_pvd(text: &str) -> Result<Vec<PvdEntry>, String> {
    let mut entries = Vec::new();
    let mut seen_collection = false;
    for ev in events(text)? {
        if let Event::Open(tag) = ev {
            match tag.name {
                "VTKFile" if tag.attr("type") != Some("Collection") => {
                    return Err(format!(
                        "VTKFile type is {:?}, not Collection",
                        tag.attr("type")
                    ));
                }
                "Collection" => seen_collection = true,
                "DataSet" => {
                    let time = tag
                        .attr("timestep")
                        .ok_or("DataSet without timestep")?
                        .parse::<f64>()
                        .map_err(|_| "DataSet with bad timestep".to_string())?;
                    let file = tag.attr("file").ok_or("DataSet without file")?.to_string();
                    entries.push(PvdEntry { time, file });
                }
                _ => {}
            }
        }
    }
    if !seen_collection {
        return Err("no <Collection> element".to_string());
    }
    Ok(entries)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("csbdem_vtk_tests_{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("create test dir");
        dir.join(name)
    }

    /// Deterministic awkward doubles: wide exponents, negatives, subnormals.
    fn awkward(i: usize) -> f64 {
        let mut x = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x5555_5555;
        x ^= x >> 29;
        let mant = (x % 1_000_003) as f64 / 1_000_003.0 + 1e-3;
        let exp = ((x >> 20) % 60) as i32 - 30;
        let v = mant * 10f64.powi(exp);
        match i % 7 {
            0 => -v,
            1 => v * 1e-300,
            2 => f64::MIN_POSITIVE / 3.0 * (i as f64 + 1.0),
            3 => 0.1 + v,
            4 => -0.0,
            _ => v,
        }
    }

    fn assert_bits(a: &[f64], b: &[f64]) {
        assert_eq!(a.len(), b.len());
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert_eq!(x.to_bits(), y.to_bits(), "value {i}: {x:?} vs {y:?}");
        }
    }

    #[test]
    fn points_round_trip_bit_exact() {
        let n = 1000;
        let pos: Vec<[f64; 3]> = (0..n)
            .map(|i| [awkward(3 * i), awkward(3 * i + 1), awkward(3 * i + 2)])
            .collect();
        let radius: Vec<f64> = (0..n).map(|i| awkward(i + 5000)).collect();
        let vel: Vec<[f64; 3]> = (0..n)
            .map(|i| [awkward(i + 7000), -1e-12, 3.5e100])
            .collect();
        let disp: Vec<[f64; 3]> = (0..n)
            .map(|i| [1.0 / (i as f64 + 3.0), 0.0, awkward(i)])
            .collect();
        let ids: Vec<i32> = (0..n as i32)
            .map(|i| if i % 2 == 0 { i } else { i32::MIN + i })
            .collect();
        let path = scratch("balls.vtu");
        let cloud = PointCloud {
            positions: &pos,
            point_data: vec![
                DataArray::Scalar {
                    name: "radius",
                    values: &radius,
                },
                DataArray::Vector {
                    name: "velocity",
                    values: &vel,
                },
                DataArray::Vector {
                    name: "displacement",
                    values: &disp,
                },
                DataArray::Int {
                    name: "id",
                    values: &ids,
                },
            ],
        };
        write_points_vtu(&path, &cloud).expect("write");
        let back = read_vtu(&path).expect("read");
        assert_bits(&back.points.concat(), &pos.concat());
        assert_eq!(back.connectivity, (0..n as i64).collect::<Vec<_>>());
        assert_eq!(back.offsets, (1..=n as i64).collect::<Vec<_>>());
        assert!(back.types.iter().all(|&t| t == VTK_VERTEX));
        assert_eq!(back.types.len(), n);
        assert!(back.cell_arrays.is_empty());
        let names: Vec<&str> = back.point_arrays.iter().map(|a| a.0.as_str()).collect();
        assert_eq!(names, ["radius", "velocity", "displacement", "id"]);
        assert_eq!(back.point_arrays[0].1, 1);
        assert_bits(&back.point_arrays[0].2, &radius);
        assert_eq!(back.point_arrays[1].1, 3);
        assert_bits(&back.point_arrays[1].2, &vel.concat());
        assert_bits(&back.point_arrays[2].2, &disp.concat());
        assert_eq!(back.point_arrays[3].1, 1);
        let ids_back: Vec<i32> = back.point_arrays[3].2.iter().map(|&v| v as i32).collect();
        assert_eq!(ids_back, ids);

        let xml = std::fs::read_to_string(&path).expect("read text");
        assert!(xml.contains("<VTKFile type=\"UnstructuredGrid\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">"));
        assert!(xml.contains("<Piece NumberOfPoints=\"1000\" NumberOfCells=\"1000\">"));
        assert!(!xml.contains("NaN") && !xml.contains("inf"));
    }

    #[test]
    fn lines_round_trip() {
        let pts: Vec<[f64; 3]> = (0..10)
            .map(|i| [i as f64 * 0.1, (i * i) as f64, -1.0])
            .collect();
        let lines: Vec<[u32; 2]> = (0..9).map(|i| [i, i + 1]).chain([[0, 9], [3, 7]]).collect();
        let fn_: Vec<f64> = (0..lines.len()).map(|i| awkward(i) * 1e3).collect();
        let normal: Vec<[f64; 3]> = (0..lines.len()).map(|i| [awkward(i), 0.5, -0.25]).collect();
        let bonded: Vec<i32> = (0..lines.len() as i32).map(|i| i % 2).collect();
        let yielded: Vec<i32> = (0..lines.len() as i32)
            .map(|i| i32::from(i % 3 == 0))
            .collect();
        let path = scratch("contacts.vtu");
        let cells = LineCells {
            points: &pts,
            lines: &lines,
            cell_data: vec![
                DataArray::Scalar {
                    name: "normal_force",
                    values: &fn_,
                },
                DataArray::Vector {
                    name: "normal",
                    values: &normal,
                },
                DataArray::Int {
                    name: "bonded",
                    values: &bonded,
                },
                DataArray::Int {
                    name: "yielded",
                    values: &yielded,
                },
            ],
        };
        write_lines_vtu(&path, &cells).expect("write");
        let back = read_vtu(&path).expect("read");
        assert_bits(&back.points.concat(), &pts.concat());
        let conn: Vec<i64> = lines
            .iter()
            .flat_map(|l| [l[0] as i64, l[1] as i64])
            .collect();
        assert_eq!(back.connectivity, conn);
        assert_eq!(
            back.offsets,
            (1..=lines.len() as i64).map(|k| 2 * k).collect::<Vec<_>>()
        );
        assert!(back.types.iter().all(|&t| t == VTK_LINE));
        assert!(back.point_arrays.is_empty());
        assert_eq!(back.cell_arrays.len(), 4);
        assert_bits(&back.cell_arrays[0].2, &fn_);
        assert_bits(&back.cell_arrays[1].2, &normal.concat());
        assert_eq!(
            back.cell_arrays[2].2,
            bonded.iter().map(|&b| b as f64).collect::<Vec<_>>()
        );
        assert_eq!(back.cell_arrays[3].0, "yielded");
        assert_eq!(
            back.cell_arrays[3].2,
            yielded.iter().map(|&b| b as f64).collect::<Vec<_>>()
        );
        let xml = std::fs::read_to_string(&path).expect("read text");
        assert!(xml.contains("<Piece NumberOfPoints=\"10\" NumberOfCells=\"11\">"));
    }

    #[test]
    fn empty_files_round_trip() {
        let p = scratch("empty_points.vtu");
        write_points_vtu(
            &p,
            &PointCloud {
                positions: &[],
                point_data: vec![DataArray::Scalar {
                    name: "radius",
                    values: &[],
                }],
            },
        )
        .expect("write");
        let back = read_vtu(&p).expect("read");
        assert!(back.points.is_empty() && back.types.is_empty());
        assert_eq!(back.point_arrays.len(), 1);
        let l = scratch("empty_lines.vtu");
        write_lines_vtu(
            &l,
            &LineCells {
                points: &[[0.0; 3]],
                lines: &[],
                cell_data: vec![],
            },
        )
        .expect("write");
        let back = read_vtu(&l).expect("read");
        assert_eq!(back.points.len(), 1);
        assert!(back.offsets.is_empty());
    }

    #[test]
    fn pvd_round_trip() {
        let entries: Vec<PvdEntry> = (0..5)
            .map(|i| PvdEntry {
                time: awkward(i).abs() + i as f64,
                file: format!("frames/balls_{i:06}.vtu"),
            })
            .chain([PvdEntry {
                time: 1e-7,
                file: "odd \"name\" & <x>.vtu".to_string(),
            }])
            .collect();
        let path = scratch("balls.pvd");
        write_pvd(&path, &entries).expect("write");
        let back = read_pvd(&path).expect("read");
        assert_eq!(back.len(), entries.len());
        for (a, b) in back.iter().zip(&entries) {
            assert_eq!(a.time.to_bits(), b.time.to_bits());
            assert_eq!(a.file, b.file);
        }
        let xml = std::fs::read_to_string(&path).expect("text");
        assert!(xml.contains("<VTKFile type=\"Collection\""));
        assert!(xml.contains("file=\"frames/balls_000000.vtu\""));
        write_pvd(&path, &[]).expect("empty pvd");
        assert!(read_pvd(&path).expect("read empty").is_empty());
    }

    #[test]
    fn mismatched_lengths_rejected() {
        let pos = [[0.0; 3]; 4];
        let r = [1.0; 3];
        let path = scratch("bad.vtu");
        let err = write_points_vtu(
            &path,
            &PointCloud {
                positions: &pos,
                point_data: vec![DataArray::Scalar {
                    name: "radius",
                    values: &r,
                }],
            },
        )
        .expect_err("short array");
        assert_eq!(err.kind(), io::ErrorKind::InvalidInput);
        assert!(err.to_string().contains("radius"), "{err}");
        assert!(!path.exists(), "nothing written on error");

        let flags = [1i32; 2];
        let err = write_lines_vtu(
            &path,
            &LineCells {
                points: &pos,
                lines: &[[0, 1]],
                cell_data: vec![DataArray::Int {
                    name: "bonded",
                    values: &flags,
                }],
            },
        )
        .expect_err("long array");
        assert_eq!(err.kind(), io::ErrorKind::InvalidInput);
        assert!(err.to_string().contains("bonded"), "{err}");

        let err = write_lines_vtu(
            &path,
            &LineCells {
                points: &pos,
                lines: &[[0, 4]],
                cell_data: vec![],
            },
        )
        .expect_err("index out of range");
        assert_eq!(err.kind(), io::ErrorKind::InvalidInput);
    }

    #[test]
    fn non_finite_rejected() {
        let pos = [[0.0, f64::NAN, 0.0]];
        let err = write_points_vtu(
            &scratch("nan.vtu"),
            &PointCloud {
                positions: &pos,
                point_data: vec![],
            },
        )
        .expect_err("nan position");
        assert_eq!(err.kind(), io::ErrorKind::InvalidInput);
        let v = [f64::INFINITY];
        let err = write_points_vtu(
            &scratch("inf.vtu"),
            &PointCloud {
                positions: &[[0.0; 3]],
                point_data: vec![DataArray::Scalar {
                    name: "speed",
                    values: &v,
                }],
            },
        )
        .expect_err("inf scalar");
        assert!(err.to_string().contains("speed"));
        let err = write_pvd(
            &scratch("nan.pvd"),
            &[PvdEntry {
                time: f64::NAN,
                file: "a.vtu".into(),
            }],
        )
        .expect_err("nan time");
        assert_eq!(err.kind(), io::ErrorKind::InvalidInput);
    }

    #[test]
    fn unwritable_path_is_error_naming_path() {
        let p = Path::new("/nonexistent_dir_csbdem/x.vtu");
        let err = write_points_vtu(
            p,
            &PointCloud {
                positions: &[],
                point_data: vec![],
            },
        )
        .expect_err("no dir");
        assert!(
            err.to_string().contains("/nonexistent_dir_csbdem/x.vtu"),
            "{err}"
        );
    }

    #[test]
    fn overwrite_is_atomic_and_leaves_no_temp() {
        let path = scratch("over.vtu");
        for k in 0..3 {
            let pos = vec![[k as f64; 3]; k + 1];
            write_points_vtu(
                &path,
                &PointCloud {
                    positions: &pos,
                    point_data: vec![],
                },
            )
            .expect("write");
            assert_eq!(read_vtu(&path).expect("read").points.len(), k + 1);
        }
        let dir = path.parent().expect("dir");
        let temps: Vec<_> = std::fs::read_dir(dir)
            .expect("list")
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().starts_with(".over.vtu"))
            .collect();
        assert!(temps.is_empty(), "{temps:?}");
    }

    #[test]
    fn reader_rejects_inconsistent_files() {
        let path = scratch("tampered.vtu");
        write_points_vtu(
            &path,
            &PointCloud {
                positions: &[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]],
                point_data: vec![],
            },
        )
        .expect("write");
        let xml = std::fs::read_to_string(&path).expect("text");
        std::fs::write(
            &path,
            xml.replace("NumberOfPoints=\"2\"", "NumberOfPoints=\"3\""),
        )
        .expect("tamper");
        let err = read_vtu(&path).expect_err("count mismatch");
        assert_eq!(err.kind(), io::ErrorKind::InvalidData);
    }
}
