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
    let value = parse_value(raw.trim());
    let segments: Vec<&str> = path.split('.').collect();
    if segments.iter().any(|s| s.is_empty()) {
        return Err((path.to_string(), "empty segment in the key path".into()));
    }
    let mut table = root;
    for (depth, seg) in segments.iter().enumerate() {
        let last = depth + 1 == segments.len();
        if last {
            table.insert((*seg).to_string(), value);
            return Ok(());
        }
        let entry = table
            .entry((*seg).to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        table = match entry {
            toml::Value::Table(t) => t,
            toml::Value::Array(items) => {
                let next = segments[depth + 1];
                let idx = match next.parse::<usize>() {
                    Ok(i) => Some(i),
                    Err(_) => items
                        .iter()
                        .position(|it| it.get("name").and_then(|n| n.as_str()) == Some(next)),
                };
                let Some(i) = idx.filter(|i| *i < items.len()) else {
                    return Err((
                        segments[..=depth + 1].join("."),
                        format!(
                            "no element `{next}` in `{seg}` (it has {} entries)",
                            items.len()
                        ),
                    ));
                };
                if depth + 2 == segments.len() {
                    items[i] = value;
                    return Ok(());
                }
                // skip the index segment
                return apply_in(
                    &mut items[i],
                    &segments[depth + 2..],
                    value,
                    &segments[..=depth + 1],
                );
            }
            _ => {
                return Err((
                    segments[..=depth].join("."),
                    "is a value, not a table: cannot set a key inside it".into(),
                ));
            }
        };
    }
    Ok(())
}

fn apply_in(
    node: &mut toml::Value,
    rest: &[&str],
    value: toml::Value,
    done: &[&str],
) -> Result<(), (String, String)> {
    let toml::Value::Table(t) = node else {
        return Err((done.join("."), "is not a table".into()));
    };
    let joined = rest.join(".");
    let mut sub = std::mem::take(t);
    let res = apply(&mut sub, &format!("{joined}=__placeholder__"));
    *t = sub;
    res.map_err(|(k, m)| (format!("{}.{}", done.join("."), k), m))?;
    // replace the placeholder with the real value
    let mut cur = t;
    for (i, seg) in rest.iter().enumerate() {
        if i + 1 == rest.len() {
            cur.insert((*seg).to_string(), value);
            return Ok(());
        }
        match cur.get_mut(*seg) {
            Some(toml::Value::Table(next)) => cur = next,
            _ => {
                return Err((
                    format!("{}.{}", done.join("."), joined),
                    "cannot set".into(),
                ));
            }
        }
    }
    Ok(())
}

fn parse_value(raw: &str) -> toml::Value {
    let doc = format!("v = {raw}");
    match doc.parse::<toml::Table>() {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or(toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
