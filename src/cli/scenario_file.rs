//! Scenario files of `recede track --config FILE`: a TOML table, or a run's `summary.json`
//! (its `scenario` object), whose keys are the long names of the command's flags.
//!
//! The file's keys become flags placed before the command line's own; a flag given on the
//! command line (or one it conflicts with, `--urdf` against a file's `robot`) replaces the
//! file's key. Values: a string, number or boolean is the flag's value (`delay = true` is
//! `--delay=true`); an array is the list a flag takes (`w-position = [1e4, 2e4]` is
//! `--w-position=1e4,2e4`), or one flag per element for a repeatable one (`push`); a table is
//! `NAME=VALUE,...` (`lock`), or `NAME:KIND=VALUE,...` with a table per name (`limit`).
use anyhow::{bail, Context, Result};
use clap::{Arg, ArgAction, Command};
use std::ffi::OsString;
use std::path::{Path, PathBuf};

/// Flags whose value is a path: a relative one in a file starts at the file's directory.
pub const PATH_KEYS: &[&str] = &["urdf", "registry", "reference-csv", "out"];

/// Flags a scenario file cannot hold.
const NOT_IN_FILES: &[&str] = &["config", "save-config", "help"];

/// `argv` with the keys of its `--config FILE` inserted as flags right after the subcommand;
/// unchanged unless it is `recede track ... --config FILE ...`.
pub fn expand(argv: Vec<OsString>, track: &Command) -> Result<Vec<OsString>> {
    if argv.get(1).and_then(|a| a.to_str()) != Some("track") {
        return Ok(argv);
    }
    let given = &argv[2..];
    let Some(file) = config_path(given) else {
        return Ok(argv);
    };
    let table = read(&file)?;
    let base = file
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf();
    let on_command_line = given_args(given, track);
    let mut inserted: Vec<OsString> = Vec::new();
    for (key, value) in &table {
        let long = key.replace('_', "-");
        let where_ = || format!("scenario file {}, key `{key}`", file.display());
        let arg = known_key(
            track,
            key,
            &long,
            &format!("scenario file {}", file.display()),
        )?;
        let overridden = on_command_line.iter().any(|given| {
            given == arg.get_id()
                || conflicting(track, arg, given)
                || track
                    .get_arguments()
                    .find(|a| a.get_id() == given)
                    .is_some_and(|a| conflicting(track, a, arg.get_id()))
        });
        if overridden {
            continue;
        }
        for token in tokens(arg, &long, value, &base).with_context(where_)? {
            check(arg, &long, &token).with_context(where_)?;
            inserted.push(token);
        }
    }
    let mut out = argv[..2].to_vec();
    out.extend(inserted);
    out.extend_from_slice(given);
    Ok(out)
}

/// The flags of the scenario `table` (keys as in a scenario file; relative paths from
/// `base`), each value checked by its flag's parser; `file` names the table in errors.
pub fn flags(
    table: &toml::Table,
    track: &Command,
    base: &Path,
    file: &str,
) -> Result<Vec<OsString>> {
    let mut out = Vec::new();
    for (key, value) in table {
        let long = key.replace('_', "-");
        let arg = known_key(track, key, &long, file)?;
        for token in
            tokens(arg, &long, value, base).with_context(|| format!("{file}, key `{key}`"))?
        {
            check(arg, &long, &token).with_context(|| format!("{file}, key `{key}`"))?;
            out.push(token);
        }
    }
    Ok(out)
}

/// The flag of `key`, or an error naming it with the nearest flag.
pub fn known_key<'a>(track: &'a Command, key: &str, long: &str, file: &str) -> Result<&'a Arg> {
    if NOT_IN_FILES.contains(&long) {
        bail!("{file}, key `{key}`: a scenario file cannot set --{long}");
    }
    track
        .get_arguments()
        .find(|a| a.get_long() == Some(long))
        .with_context(|| {
            format!(
                "{file}, key `{key}`: not a setting of `recede track`{}; the keys are the long names of its flags (see `recede track --help`)",
                suggestion(long, track)
                    .map(|s| format!(" (did you mean `{s}`?)"))
                    .unwrap_or_default()
            )
        })
}

/// The value of the last `--config FILE` / `--config=FILE` before a `--`.
fn config_path(args: &[OsString]) -> Option<PathBuf> {
    let mut found = None;
    let mut args = args.iter();
    while let Some(arg) = args.next() {
        let text = arg.to_string_lossy();
        if text == "--" {
            break;
        }
        if text == "--config" {
            found = args.next().map(PathBuf::from);
        } else if let Some(path) = text.strip_prefix("--config=") {
            found = Some(PathBuf::from(path));
        }
    }
    found
}

/// The ids of the flags `args` gives, by long name or alias.
fn given_args(args: &[OsString], track: &Command) -> Vec<clap::Id> {
    let mut ids = Vec::new();
    for arg in args {
        let text = arg.to_string_lossy();
        if text == "--" {
            break;
        }
        let Some(name) = text.strip_prefix("--") else {
            continue;
        };
        let name = name.split('=').next().unwrap_or_default();
        if let Some(found) = track.get_arguments().find(|a| {
            a.get_long() == Some(name)
                || a.get_all_aliases()
                    .is_some_and(|aliases| aliases.contains(&name))
        }) {
            ids.push(found.get_id().clone());
        }
    }
    ids
}

fn conflicting(track: &Command, arg: &Arg, other: &clap::Id) -> bool {
    track
        .get_arg_conflicts_with(arg)
        .iter()
        .any(|a| a.get_id() == other)
}

/// The scenario table of `path`: a TOML file, or JSON (a summary's `scenario` object, or a
/// bare object).
pub fn read(path: &Path) -> Result<toml::Table> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read scenario file {}", path.display()))?;
    let json = path.extension().is_some_and(|e| e == "json");
    if !json {
        return toml::from_str(&text)
            .with_context(|| format!("scenario file {} is not valid TOML", path.display()));
    }
    let value: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("scenario file {} is not valid JSON", path.display()))?;
    let object = match value.get("scenario") {
        Some(scenario) => scenario.clone(),
        None => value,
    };
    match json_to_toml(&object, "") {
        Ok(toml::Value::Table(table)) => Ok(table),
        Ok(_) => bail!(
            "scenario file {}: expected an object of settings (or a summary.json with one under `scenario`)",
            path.display()
        ),
        Err(key) => bail!(
            "scenario file {}, key `{key}`: null is not a value; leave the key out for the default",
            path.display()
        ),
    }
}

/// `value` as TOML; `Err(key)` names a null.
fn json_to_toml(value: &serde_json::Value, key: &str) -> Result<toml::Value, String> {
    use serde_json::Value as J;
    Ok(match value {
        J::Null => return Err(key.to_string()),
        J::Bool(b) => toml::Value::Boolean(*b),
        J::Number(n) => match n.as_i64() {
            Some(i) => toml::Value::Integer(i),
            None => toml::Value::Float(n.as_f64().unwrap_or(f64::NAN)),
        },
        J::String(s) => toml::Value::String(s.clone()),
        J::Array(items) => toml::Value::Array(
            items
                .iter()
                .map(|v| json_to_toml(v, key))
                .collect::<Result<_, _>>()?,
        ),
        J::Object(map) => toml::Value::Table(
            map.iter()
                .map(|(k, v)| Ok((k.clone(), json_to_toml(v, k)?)))
                .collect::<Result<_, String>>()?,
        ),
    })
}

/// The command-line tokens of one key.
fn tokens(arg: &Arg, long: &str, value: &toml::Value, base: &Path) -> Result<Vec<OsString>> {
    let flag = |text: String| -> OsString {
        if PATH_KEYS.contains(&long) && Path::new(&text).is_relative() {
            let mut token = OsString::from(format!("--{long}="));
            token.push(base.join(text));
            token
        } else {
            OsString::from(format!("--{long}={text}"))
        }
    };
    Ok(match value {
        toml::Value::Array(items) if matches!(arg.get_action(), ArgAction::Append) => items
            .iter()
            .map(|item| scalar(item).map(flag))
            .collect::<Result<_>>()?,
        toml::Value::Array(items) => vec![flag(
            items
                .iter()
                .map(scalar)
                .collect::<Result<Vec<_>>>()?
                .join(","),
        )],
        toml::Value::Table(entries) => {
            let mut parts = Vec::new();
            for (name, entry) in entries {
                match entry {
                    toml::Value::Table(kinds) => {
                        for (kind, v) in kinds {
                            parts.push(format!("{name}:{kind}={}", scalar(v)?));
                        }
                    }
                    v => parts.push(format!("{name}={}", scalar(v)?)),
                }
            }
            vec![flag(parts.join(","))]
        }
        v => vec![flag(scalar(v)?)],
    })
}

fn scalar(value: &toml::Value) -> Result<String> {
    Ok(match value {
        toml::Value::String(s) => s.clone(),
        toml::Value::Integer(i) => i.to_string(),
        // Debug prints the shortest digits that read back as the same f64.
        toml::Value::Float(f) => format!("{f:?}"),
        toml::Value::Boolean(b) => b.to_string(),
        toml::Value::Datetime(d) => bail!("a date ({d}) is no setting"),
        toml::Value::Array(_) | toml::Value::Table(_) => {
            bail!("expected a number, string or boolean, found a nested list or table")
        }
    })
}

/// Parses `token` (`--LONG=VALUE`) with `arg`'s own parser, so that a bad value is reported
/// with its key.
fn check(arg: &Arg, long: &str, token: &OsString) -> Result<()> {
    let Some(value) = token
        .to_str()
        .and_then(|t| t.strip_prefix(&format!("--{long}=")))
    else {
        // Not UTF-8: a path, which the parser takes as it is.
        return Ok(());
    };
    let mut probe = Arg::new("value")
        .long("value")
        .value_parser(arg.get_value_parser().clone())
        .action(arg.get_action().clone())
        .allow_hyphen_values(true)
        .require_equals(true);
    if let Some(range) = arg.get_num_args() {
        probe = probe.num_args(range);
    }
    let probe = Command::new("track")
        .no_binary_name(true)
        .disable_help_flag(true)
        .arg(probe);
    match probe.try_get_matches_from([format!("--value={value}")]) {
        Ok(_) => Ok(()),
        Err(error) => {
            // clap's message up to its usage, with the probe's flag named as the key's.
            let text = error.to_string();
            let message: Vec<&str> = text
                .lines()
                .take_while(|l| !l.trim().is_empty())
                .map(str::trim)
                .collect();
            let mut message = message.join(" ");
            if let Some(start) = message.find("'--value") {
                if let Some(len) = message[start + 1..].find('\'') {
                    message.replace_range(start..start + len + 2, &format!("--{long}"));
                }
            }
            bail!("{}", message.strip_prefix("error: ").unwrap_or(&message))
        }
    }
}

/// The long name nearest `key` (at most two edits away).
fn suggestion(key: &str, track: &Command) -> Option<String> {
    track
        .get_arguments()
        .filter_map(|a| a.get_long())
        .map(|long| (edit_distance(key, long), long))
        .filter(|(d, _)| *d <= 2)
        .min()
        .map(|(_, long)| long.to_string())
}

fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut previous = row[0];
        row[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let substitution = previous + usize::from(ca != cb);
            previous = row[j + 1];
            row[j + 1] = substitution.min(row[j] + 1).min(previous + 1);
        }
    }
    row[b.len()]
}

/// `settings` (key, value in flag order) as a scenario file: grouped under the command's
/// help headings, `header` as a comment on top.
pub fn to_toml(settings: &[(&str, toml::Value)], track: &Command, header: &str) -> String {
    let mut text: String = header.lines().map(|l| format!("# {l}\n")).collect();
    // Headings in the order `--help` shows them, each key once under its own.
    let mut headings: Vec<&str> = Vec::new();
    for arg in track.get_arguments() {
        let group = arg.get_help_heading().unwrap_or("Options");
        if !headings.contains(&group) {
            headings.push(group);
        }
    }
    for group in headings {
        let mut first = true;
        for arg in track
            .get_arguments()
            .filter(|a| a.get_help_heading().unwrap_or("Options") == group)
        {
            let Some(long) = arg.get_long() else {
                continue;
            };
            let Some((_, value)) = settings.iter().find(|(key, _)| *key == long) else {
                continue;
            };
            if first {
                text += &format!("\n# {group}\n");
                first = false;
            }
            text += &format!("{long} = {value}\n");
        }
    }
    text
}

/// `settings` as the `scenario` object of a summary.json: non-finite numbers as the strings
/// `inf` / `-inf` (JSON has no such number; the flags read them).
pub fn to_json(settings: &[(&str, toml::Value)]) -> serde_json::Value {
    fn convert(value: &toml::Value) -> serde_json::Value {
        use serde_json::Value as J;
        match value {
            toml::Value::String(s) => J::String(s.clone()),
            toml::Value::Integer(i) => J::from(*i),
            toml::Value::Float(f) if f.is_finite() => J::from(*f),
            toml::Value::Float(f) => J::String(format!("{f:?}")),
            toml::Value::Boolean(b) => J::Bool(*b),
            toml::Value::Datetime(d) => J::String(d.to_string()),
            toml::Value::Array(items) => J::Array(items.iter().map(convert).collect()),
            toml::Value::Table(entries) => J::Object(
                entries
                    .iter()
                    .map(|(k, v)| (k.clone(), convert(v)))
                    .collect(),
            ),
        }
    }
    serde_json::Value::Object(
        settings
            .iter()
            .map(|(k, v)| (k.to_string(), convert(v)))
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edit_distance_counts_insertions_deletions_and_substitutions() {
        assert_eq!(edit_distance("horizon", "horizon"), 0);
        assert_eq!(edit_distance("horizn", "horizon"), 1);
        assert_eq!(edit_distance("hrizn", "horizon"), 2);
        assert_eq!(edit_distance("ts", "seed"), 4);
    }
}
