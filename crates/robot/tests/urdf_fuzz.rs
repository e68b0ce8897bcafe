//! Fuzzing of the URDF reader inside `cargo test`: random bytes, XML-ish token soup, and
//! mutations of valid URDFs (byte flips, truncations, duplicated or deleted elements,
//! swapped attribute values, numbers replaced by NaN/inf/huge/negative, inserted hostile
//! fragments), through [`RobotModel::from_urdf_file`] (the CLI's entry point) or
//! [`RobotModel::from_urdf_str`], which it calls, with random locks and limit overrides now
//! and then. Every case must give a model or an error,
//! never a panic, within a second.
//!
//! `RECEDE_FUZZ_CASES` sets the number of cases (default [`DEFAULT_CASES`], a few seconds),
//! `RECEDE_FUZZ_SEED` the seed, and `RECEDE_FUZZ_URDFS` adds URDF files to mutate
//! (separated by `:`), e.g. the example-robot-data arms.
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use recede_robot::urdf::{LimitOverride, LoadOptions};
use recede_robot::RobotModel;

const DEFAULT_CASES: usize = 10_000;
const DEFAULT_SEED: u64 = 0x5552_4446;
const BUDGET: Duration = Duration::from_secs(1);

/// The valid URDFs mutated by default: the project's robots and the corpus' valid cases.
fn seeds() -> Vec<(String, Vec<u8>)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut files: Vec<PathBuf> = [
        "robots/joint_1dof.urdf",
        "robots/planar_2link.urdf",
        "tests/urdf/valid_2dof.urdf",
        "tests/urdf/continuous_and_prismatic.urdf",
        "tests/urdf/degenerate_limits.urdf",
        "tests/urdf/mimic_joint.urdf",
        "tests/urdf/namespaced_elements.urdf",
    ]
    .iter()
    .map(|f| root.join(f))
    .collect();
    if let Ok(extra) = std::env::var("RECEDE_FUZZ_URDFS") {
        files.extend(
            extra
                .split(':')
                .filter(|s| !s.is_empty())
                .map(PathBuf::from),
        );
    }
    files
        .into_iter()
        .map(|f| {
            let bytes = std::fs::read(&f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            (f.display().to_string(), bytes)
        })
        .collect()
}

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Replacements for a number.
const NUMBERS: [&str; 24] = [
    "NaN", "nan", "-NaN", "inf", "-inf", "infinity", "1e400", "-1e400", "1e-400", "1e308",
    "-1e308", "0", "-0", "-1", "-1000", "1e20", "", "0x10", " ", "1 2", "1,5", "1e", "--1",
    "4.9e-324",
];

/// Fragments to insert: namespaced, repeated, unsupported and hostile markup.
const FRAGMENTS: [&str; 30] = [
    r#"<x:limit lower="-9" upper="9" velocity="1" effort="1"/>"#,
    r#"<limit lower="-9" upper="9" velocity="1" effort="1"/>"#,
    r#"<limit x:upper="3"/>"#,
    r#" xmlns:x="http://example.com/x""#,
    r#"<!DOCTYPE robot [<!ENTITY e "1">]>"#,
    "&e;",
    "&amp;",
    "&#0;",
    "&#x1F600;",
    "<![CDATA[<joint>]]>",
    r#"<robot name="second"><link name="x"/></robot>"#,
    r#"<link name="base"/>"#,
    r#"<link name="link1"/>"#,
    r#"<joint name="joint1" type="fixed"><parent link="base"/><child link="base"/></joint>"#,
    r#"<joint name="p" type="planar"><parent link="base"/><child link="link1"/></joint>"#,
    r#"<joint name="f" type="floating"><parent link="base"/><child link="link1"/></joint>"#,
    r#"<mimic joint="joint1" multiplier="NaN"/>"#,
    r#"<inertial><mass value="-1"/><inertia ixx="1" ixy="2" ixz="3" iyy="1" iyz="2" izz="1"/></inertial>"#,
    r#"<axis xyz="0 0 0"/>"#,
    r#"<origin xyz="0 0 0" rpy="0 0 0" quat_xyzw="0 0 0 0"/>"#,
    r#"<dynamics damping="inf"/>"#,
    r#"<safety_controller k_velocity="1" soft_lower_limit="NaN"/>"#,
    r#"<visual><geometry><box size="1 1"/></geometry></visual>"#,
    r#"<geometry><teapot/></geometry>"#,
    "</robot>",
    "</joint>",
    r#"<?xml version="1.0" encoding="UTF-16"?>"#,
    "<!-- <joint> -->",
    "\u{feff}",
    r#" version="1.2""#,
];

/// Tokens for XML-ish soup.
const TOKENS: [&str; 24] = [
    "<", ">", "/", "</", "/>", "=", "\"", " ", "\n", "robot", "link", "joint", "name", "type",
    "revolute", "parent", "child", "limit", "x:", "1", "-2.5", "NaN", "&", ";",
];

/// The byte range of a random element of `text` (from `<name` to its end tag or `/>`).
fn element_span(rng: &mut ChaCha8Rng, text: &[u8]) -> Option<(usize, usize)> {
    let starts: Vec<usize> = (0..text.len())
        .filter(|&i| text[i] == b'<' && text.get(i + 1).is_some_and(u8::is_ascii_alphabetic))
        .collect();
    let start = pick(rng, &starts)?;
    let name_end = (start + 1..text.len())
        .find(|&i| !(text[i].is_ascii_alphanumeric() || text[i] == b'_' || text[i] == b':'))
        .unwrap_or(text.len());
    let gt = (name_end..text.len()).find(|&i| text[i] == b'>')?;
    if text[gt - 1] == b'/' {
        return Some((start, gt + 1));
    }
    let close = [b"</".as_slice(), &text[start + 1..name_end], b">"].concat();
    match text[gt..]
        .windows(close.len())
        .position(|w| w == close.as_slice())
    {
        Some(at) => Some((start, gt + at + close.len())),
        None => Some((start, gt + 1)),
    }
}

/// Byte ranges of attribute values (inside the quotes).
fn value_spans(text: &[u8]) -> Vec<(usize, usize)> {
    let mut spans = Vec::new();
    let mut i = 0;
    while i + 1 < text.len() {
        if text[i] == b'=' && text[i + 1] == b'"' {
            if let Some(len) = text[i + 2..].iter().position(|&b| b == b'"') {
                spans.push((i + 2, i + 2 + len));
                i += 2 + len;
            }
        }
        i += 1;
    }
    spans
}

/// Byte ranges of numbers.
fn number_spans(text: &[u8]) -> Vec<(usize, usize)> {
    let numeric = |b: u8| b.is_ascii_digit() || b"+-.eE".contains(&b);
    let mut spans = Vec::new();
    let mut i = 0;
    while i < text.len() {
        if numeric(text[i]) && (i == 0 || !text[i - 1].is_ascii_alphanumeric()) {
            let end = (i..text.len())
                .find(|&j| !numeric(text[j]))
                .unwrap_or(text.len());
            if text[i..end].iter().any(u8::is_ascii_digit) {
                spans.push((i, end));
            }
            i = end;
        }
        i += 1;
    }
    spans
}

fn pick<T: Copy>(rng: &mut ChaCha8Rng, items: &[T]) -> Option<T> {
    (!items.is_empty()).then(|| items[rng.random_range(0..items.len())])
}

/// One random edit of `text`.
fn mutate(rng: &mut ChaCha8Rng, text: &mut Vec<u8>) {
    let len = text.len();
    let at = rng.random_range(0..=len);
    match rng.random_range(0..11) {
        0 if len > 0 => {
            let i = rng.random_range(0..len);
            text[i] ^= rng.random_range(1..=255u8);
        }
        1 if len > 0 => {
            let i = rng.random_range(0..len);
            text[i] = pick(rng, b"<>\"/&= \0\xff\xc3").unwrap_or(b' ');
        }
        2 => text.truncate(at),
        3 => {
            let end = (at + rng.random_range(1..64)).min(len);
            text.drain(at..end);
        }
        4 => {
            if let Some((s, e)) = element_span(rng, text) {
                let copy = text[s..e].to_vec();
                let to = if rng.random_bool(0.5) {
                    e
                } else {
                    at.min(text.len())
                };
                text.splice(to..to, copy);
            }
        }
        5 => {
            if let Some((s, e)) = element_span(rng, text) {
                text.drain(s..e);
            }
        }
        6 => {
            let spans = value_spans(text);
            if let (Some(a), Some(b)) = (pick(rng, &spans), pick(rng, &spans)) {
                let (a, b) = if a.0 <= b.0 { (a, b) } else { (b, a) };
                if a.1 <= b.0 {
                    let (va, vb) = (text[a.0..a.1].to_vec(), text[b.0..b.1].to_vec());
                    text.splice(b.0..b.1, va);
                    text.splice(a.0..a.1, vb);
                }
            }
        }
        7 | 8 => {
            if let Some((s, e)) = pick(rng, &number_spans(text)) {
                let n = pick(rng, &NUMBERS).unwrap_or("NaN");
                text.splice(s..e, n.bytes());
            }
        }
        9 => {
            let fragment = pick(rng, &FRAGMENTS).unwrap_or("<");
            text.splice(at..at, fragment.bytes());
        }
        _ if len > 0 => {
            let s = rng.random_range(0..len);
            let e = (s + rng.random_range(1..200)).min(len);
            let copy = text[s..e].to_vec();
            text.splice(at..at, copy);
        }
        _ => {}
    }
}

/// One case: the bytes and the load options.
fn case(rng: &mut ChaCha8Rng, seeds: &[(String, Vec<u8>)]) -> (Vec<u8>, LoadOptions) {
    let bytes = match rng.random_range(0..10) {
        0 => (0..rng.random_range(0..512))
            .map(|_| rng.random())
            .collect(),
        1 => (0..rng.random_range(0..200))
            .flat_map(|_| pick(rng, &TOKENS).unwrap_or("<").bytes())
            .collect(),
        _ => {
            let mut text = seeds[rng.random_range(0..seeds.len())].1.clone();
            for _ in 0..rng.random_range(1..=4) {
                mutate(rng, &mut text);
            }
            text
        }
    };
    let mut options = LoadOptions::default();
    let text = String::from_utf8_lossy(&bytes);
    let joints: Vec<&str> = text
        .split("<joint name=\"")
        .skip(1)
        .filter_map(|s| s.split('"').next())
        .collect();
    if let Some(joint) = pick(rng, &joints) {
        if rng.random_bool(0.15) {
            options = options.lock(joint, rng.random_range(-2.5..2.5));
        }
        if rng.random_bool(0.1) {
            let mut value = || match rng.random_range(0..4) {
                0 => None,
                1 => Some(f64::NAN),
                2 => Some(-rng.random_range(0.0..3.0)),
                _ => Some(rng.random_range(0.0..3.0)),
            };
            options = options.limit_override(LimitOverride {
                lower: value(),
                upper: value(),
                velocity: value(),
                effort: value(),
                ..LimitOverride::new(joint)
            });
        }
    }
    (bytes, options)
}

#[test]
fn random_and_mutated_urdfs_never_panic_and_finish_within_a_second() {
    let cases = env_or("RECEDE_FUZZ_CASES", DEFAULT_CASES);
    let seed = env_or("RECEDE_FUZZ_SEED", DEFAULT_SEED);
    let seeds = seeds();
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("urdf_fuzz");
    std::fs::create_dir_all(&dir).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut loaded, mut failures) = (0usize, Vec::new());
    let (mut slowest, mut slowest_case) = (Duration::ZERO, 0);
    let start = Instant::now();
    for k in 0..cases {
        let (bytes, options) = case(&mut rng, &seeds);
        // Text goes in as a string, and every eighth case and all non-UTF-8 bytes through a
        // file (the rest is the same code; writing thousands of files costs more than the
        // reading). A new file each time: rewriting one makes the filesystem flush it.
        let text = std::str::from_utf8(&bytes).ok().filter(|_| k % 8 != 0);
        let path = dir.join(format!("case_{k}.urdf"));
        if text.is_none() {
            std::fs::write(&path, &bytes).unwrap();
        }
        let t = Instant::now();
        let outcome = catch_unwind(AssertUnwindSafe(|| match text {
            Some(text) => RobotModel::from_urdf_str(text, &options),
            None => RobotModel::from_urdf_file(&path, &options),
        }));
        let elapsed = t.elapsed();
        if text.is_none() {
            std::fs::remove_file(&path).unwrap();
        }
        if elapsed > slowest {
            (slowest, slowest_case) = (elapsed, k);
        }
        let problem = match outcome {
            Err(_) => Some("panicked"),
            Ok(_) if elapsed > BUDGET => Some("too slow"),
            Ok(Ok(_)) => {
                loaded += 1;
                None
            }
            Ok(Err(e)) => (e.to_string().is_empty()).then_some("empty message"),
        };
        if let Some(problem) = problem {
            let kept = dir.join(format!("failure_{seed}_{k}.urdf"));
            std::fs::write(&kept, &bytes).unwrap();
            failures.push(format!(
                "case {k} {problem} ({elapsed:?}, {options:?}): {}",
                kept.display()
            ));
        }
    }
    eprintln!(
        "{cases} cases (seed {seed}) in {:?}: {loaded} loaded, slowest {slowest:?} (case {slowest_case})",
        start.elapsed()
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    // The mutations keep some inputs valid: the loop reaches the model, not only the parser.
    assert!(loaded > cases / 50, "only {loaded} of {cases} loaded");
}
