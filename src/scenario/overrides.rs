//! `--set key.path=value`: edits the parsed TOML before it is validated, so an override
//! gets exactly the checks a value written in the file gets.
//!
//! Path segments are table keys; inside an array a segment is an index (`stage.2.until.steps`)
//! or, for arrays of tables with a `name`, that name (`stage.load.until.strain`). The value
//! is read as a TOML value (`0.1`, `true`, `[0, 0, -1]`, `"auto"`); anything that does not
//! parse as one is taken as a string.

/// Applies one override; the error is `(key, message)`.
pub fn apply(root: &mut toml::Table, assignment: &str) -> Result<(), (String, String)> {
    let Some((path, raw)) = assignment.split_once('=') else {
        return Err((
            assignment.to_string(),
            "--set needs key.path=value".to_string(),
        ));
    };
    let path = path.trim();
    let segments: Vec<&str> = path.split('.').collect();
    if segments.iter().any(|s| s.is_empty()) {
        return Err((path.to_string(), "empty segment in the key path".into()));
    }
    let mut node = toml::Value::Table(std::mem::take(root));
    let value = parse_value(raw.trim()).map_err(|e| (path.to_string(), e))?;
    let result = set(&mut node, &segments, value, 0);
    if let toml::Value::Table(t) = node {
        *root = t;
    }
    result
}

/// The key `path` names in `root`, with each element of a named array given by its index
/// (`stage.bond.x` is `stage.1.x` when `bond` is the second stage), so that two spellings
/// of one key compare equal. Segments below what `root` holds stay as written.
pub fn canonical_path(root: &toml::Table, path: &str) -> String {
    let segments: Vec<&str> = path.trim().split('.').collect();
    let mut current: Option<&toml::Value> = None;
    let mut out = Vec::with_capacity(segments.len());
    for (depth, seg) in segments.iter().enumerate() {
        let next = match (depth, current) {
            (0, _) => root.get(*seg),
            (_, Some(toml::Value::Table(t))) => t.get(*seg),
            (_, Some(toml::Value::Array(items))) => {
                let index = seg.parse::<usize>().ok().or_else(|| {
                    items
                        .iter()
                        .position(|it| it.get("name").and_then(|n| n.as_str()) == Some(*seg))
                });
                if let Some(i) = index {
                    out.push(i.to_string());
                    current = items.get(i);
                    continue;
                }
                None
            }
            _ => None,
        };
        out.push(seg.to_string());
        current = next;
    }
    out.join(".")
}

/// The override, of those applied, that set the key an error names, if one did: the last
/// whose path is the key or a table above it, so that an error about a value an override
/// wrote, or inside a table it wrote, names it. An error about a table the override only
/// wrote into (a missing field, two sources of balls) names none: the override may not be
/// the one at fault. `applied` holds each override's path with array elements by index, as
/// [`canonical_path`] gave it before the override was applied (a later override may rename
/// the element); `key` is written as the checks write it (`stage[0].until`).
pub fn setting<'a>(applied: &[(String, &'a str)], key: &str) -> Option<&'a str> {
    if key.is_empty() {
        return None;
    }
    let key = key.replace('[', ".").replace(']', "");
    let key: Vec<&str> = key.split('.').collect();
    applied.iter().rev().find_map(|(path, assignment)| {
        let path: Vec<&str> = path.split('.').collect();
        key.starts_with(&path).then_some(*assignment)
    })
}

/// Sets `segments[depth..]` below `node`.
fn set(
    node: &mut toml::Value,
    segments: &[&str],
    value: toml::Value,
    depth: usize,
) -> Result<(), (String, String)> {
    let seg = segments[depth];
    let last = depth + 1 == segments.len();
    let here = || segments[..=depth].join(".");
    match node {
        toml::Value::Table(t) => {
            if last {
                t.insert(seg.to_string(), value);
                return Ok(());
            }
            let child = t
                .entry(seg.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            set(child, segments, value, depth + 1)
        }
        toml::Value::Array(items) => {
            let index = match seg.parse::<usize>() {
                Ok(i) => Some(i),
                Err(_) => items
                    .iter()
                    .position(|it| it.get("name").and_then(|n| n.as_str()) == Some(seg)),
            };
            let Some(i) = index.filter(|i| *i < items.len()) else {
                return Err((
                    here(),
                    format!(
                        "no element `{seg}` here (there are {} entries)",
                        items.len()
                    ),
                ));
            };
            if last {
                items[i] = value;
                return Ok(());
            }
            set(&mut items[i], segments, value, depth + 1)
        }
        _ => Err((
            segments[..depth].join("."),
            "is a value, not a table: cannot set a key inside it".into(),
        )),
    }
}

/// The value of an override: TOML, or else a bare string, except where it was meant as
/// TOML (a table, an array, a quoted string or a number) and does not parse: then the error
/// says so, where it used to become a string that the scenario's check called "invalid
/// type: string".
fn parse_value(raw: &str) -> Result<toml::Value, String> {
    let doc = format!("v = {raw}");
    match doc.parse::<toml::Table>() {
        Ok(mut t) => Ok(t
            .remove("v")
            .unwrap_or(toml::Value::String(raw.to_string()))),
        Err(e) => {
            let numeric = raw.starts_with(|c: char| c.is_ascii_digit() || c == '+' || c == '-')
                && raw
                    .chars()
                    .all(|c| c.is_ascii_digit() || matches!(c, '.' | 'e' | 'E' | '+' | '-' | '_'));
            let meant_as_toml = raw.starts_with(['{', '[', '"', '\'']) || numeric;
            if meant_as_toml {
                let why = e.message().trim().to_string();
                Err(match numeric {
                    true => format!(
                        "--set value `{raw}` is not a number TOML holds ({why}; integers go up to 9223372036854775807)"
                    ),
                    false => format!("--set value `{raw}` is not a TOML value ({why})"),
                })
            } else {
                Ok(toml::Value::String(raw.to_string()))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A value meant as TOML that does not parse is an error that says so; other words are
    /// strings.
    #[test]
    fn a_value_meant_as_toml_must_parse() {
        let mut t: toml::Table = "name = \"a\"\n".parse().unwrap();
        let (key, msg) = apply(&mut t, "motion.measure_every=18446744073709551616").unwrap_err();
        assert_eq!(key, "motion.measure_every");
        assert!(msg.contains("is not a number TOML holds"), "{msg}");
        let (key, msg) = apply(&mut t, "stage.until={steps=").unwrap_err();
        assert_eq!(key, "stage.until");
        assert!(msg.contains("`{steps=` is not a TOML value"), "{msg}");
        assert!(apply(&mut t, "name=2024-run").is_ok());
        assert_eq!(t["name"].as_str(), Some("2024-run"));
        assert!(apply(&mut t, "motion.time_step=auto").is_ok());
        assert!(apply(&mut t, "seed=-3").is_ok());
        assert_eq!(t["seed"].as_integer(), Some(-3));
    }

    /// A stage named or numbered is one key; names of nothing stay as written.
    #[test]
    fn a_named_element_and_its_index_are_one_key() {
        let t: toml::Table = "seed = 1\n[[stage]]\nname = \"pack\"\n[[stage]]\nname = \"bond\"\n"
            .parse()
            .unwrap();
        assert_eq!(canonical_path(&t, "stage.bond.x.y"), "stage.1.x.y");
        assert_eq!(canonical_path(&t, "stage.1.x.y"), "stage.1.x.y");
        assert_eq!(canonical_path(&t, "stage.pack"), "stage.0");
        assert_eq!(canonical_path(&t, "stage.load.x"), "stage.load.x");
        assert_eq!(canonical_path(&t, "seed"), "seed");
        assert_eq!(canonical_path(&t, "motion.safety"), "motion.safety");
    }

    #[test]
    fn sets_nested_and_array_elements() {
        let mut t: toml::Table =
            "a = 1\n[b]\nc = 2\n[[stage]]\nname = \"load\"\nx = 1\n[[stage]]\nname = \"two\"\n"
                .parse()
                .unwrap();
        apply(&mut t, "b.c=3.5").unwrap();
        apply(&mut t, "stage.load.x=7").unwrap();
        apply(&mut t, "stage.1.y=[1, 2]").unwrap();
        apply(&mut t, "s=auto").unwrap();
        assert_eq!(t["b"]["c"].as_float(), Some(3.5));
        assert_eq!(t["stage"][0]["x"].as_integer(), Some(7));
        assert_eq!(t["stage"][1]["y"].as_array().map(|a| a.len()), Some(2));
        assert_eq!(t["s"].as_str(), Some("auto"));
        assert!(apply(&mut t, "stage.nope.x=1").is_err());
        assert!(apply(&mut t, "a.b=1").is_err());
        assert!(apply(&mut t, "novalue").is_err());
    }
}
