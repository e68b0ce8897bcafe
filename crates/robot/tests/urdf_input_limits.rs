//! What the URDF reader refuses to read, and the sizes it still reads fast: special files,
//! files over `MAX_URDF_BYTES`, nesting past `MAX_XML_DEPTH`, megabyte attribute values,
//! chains of thousands of links. Large inputs are generated here, not kept in `tests/urdf/`.
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use recede_robot::urdf::{LoadOptions, MAX_URDF_BYTES, MAX_XML_DEPTH};
use recede_robot::{RobotError, RobotModel};

/// CPU time every case here may take, on the dev profile (opt-level 3).
const BUDGET: Duration = Duration::from_secs(1);

/// Wall time after which a load counts as hung.
const HUNG: Duration = Duration::from_secs(20);

/// CPU time of the calling thread where Linux tells it (`/proc/thread-self/schedstat`,
/// nanoseconds on the CPU), else wall time: on a machine shared with other work, the time a
/// load waits for a CPU is not the reader's.
fn thread_time() -> Duration {
    static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .map(Duration::from_nanos)
        .unwrap_or_else(|| START.get_or_init(Instant::now).elapsed())
}

/// A fresh directory for one test's files.
fn scratch(test: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("urdf_input_limits_{test}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Loads `path` in its own thread, so that a read that blocks fails the test instead of
/// hanging it, checking the time it takes.
fn load_file(path: &Path) -> Result<RobotModel, RobotError> {
    let (tx, rx) = std::sync::mpsc::channel();
    let path = path.to_path_buf();
    std::thread::spawn(move || {
        let start = thread_time();
        let result = RobotModel::from_urdf_file(&path, &LoadOptions::default());
        let _ = tx.send((result, thread_time() - start));
    });
    let (result, used) = rx
        .recv_timeout(HUNG)
        .unwrap_or_else(|_| panic!("loading did not finish within {HUNG:?}"));
    assert!(used < BUDGET, "took {used:?}");
    result
}

/// Loads `xml`, checking the time it takes: the least of up to three tries, since even CPU
/// time grows when other processes share the cores' caches (tests here run in parallel).
fn load_str(xml: &str) -> Result<RobotModel, RobotError> {
    let mut least = Duration::MAX;
    for _ in 0..3 {
        let start = thread_time();
        let result = RobotModel::from_urdf_str(xml, &LoadOptions::default());
        least = least.min(thread_time() - start);
        if least < BUDGET {
            return result;
        }
    }
    panic!("{} bytes took {least:?}", xml.len());
}

const INERTIAL: &str = r#"<inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>"#;

fn revolute(name: &str, parent: &str, child: &str) -> String {
    format!(
        r#"<joint name="{name}" type="revolute"><origin xyz="0 0 0.1"/><parent link="{parent}"/><child link="{child}"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>"#
    )
}

/// A serial chain of `n` revolute joints: links `l0` (base) .. `l{n}`.
fn chain(n: usize) -> String {
    let mut xml = String::from("<robot name=\"chain\">\n<link name=\"l0\"/>\n");
    for i in 1..=n {
        xml.push_str(&format!("<link name=\"l{i}\">{INERTIAL}</link>\n"));
        xml.push_str(&revolute(
            &format!("j{i}"),
            &format!("l{}", i - 1),
            &format!("l{i}"),
        ));
        xml.push('\n');
    }
    xml.push_str("</robot>\n");
    xml
}

fn valid_2dof() -> String {
    std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/urdf/valid_2dof.urdf"),
    )
    .unwrap()
}

#[cfg(unix)]
#[test]
fn dev_zero_is_refused_before_reading() {
    match load_file(Path::new("/dev/zero")) {
        Err(e @ RobotError::NotRegularFile { .. }) => {
            let message = e.to_string();
            let RobotError::NotRegularFile { path, kind } = e else {
                unreachable!()
            };
            assert_eq!(
                (path.as_path(), kind),
                (Path::new("/dev/zero"), "a character device")
            );
            assert!(
                message.contains("/dev/zero is a character device, not a regular file"),
                "{message}"
            );
        }
        other => panic!("{:?}", other.map(|m| m.dof())),
    }
}

#[cfg(unix)]
#[test]
fn fifo_is_refused_without_blocking() {
    let fifo = scratch("fifo").join("robot.urdf");
    let status = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .expect("mkfifo runs");
    assert!(status.success());
    // Opening a FIFO for reading blocks until a writer comes: the type is checked first.
    match load_file(&fifo) {
        Err(RobotError::NotRegularFile { kind, .. }) => assert_eq!(kind, "a FIFO (named pipe)"),
        other => panic!("{:?}", other.map(|m| m.dof())),
    }
}

#[test]
fn directory_is_refused() {
    let dir = scratch("directory");
    match load_file(&dir) {
        Err(
            e @ RobotError::NotRegularFile {
                kind: "a directory",
                ..
            },
        ) => {
            assert!(
                e.to_string().contains("pass the path of a .urdf file"),
                "{e}"
            )
        }
        other => panic!("{:?}", other.map(|m| m.dof())),
    }
}

#[test]
fn file_over_the_size_limit_is_refused_from_its_size() {
    let path = scratch("too_large").join("robot.urdf");
    // Sparse: nothing is written, and nothing must be read.
    let file = std::fs::File::create(&path).unwrap();
    file.set_len(MAX_URDF_BYTES + 1).unwrap();
    drop(file);
    match load_file(&path) {
        Err(e @ RobotError::TooLarge { .. }) => {
            let message = e.to_string();
            let RobotError::TooLarge {
                path: p,
                size,
                at_least,
                max,
            } = e
            else {
                unreachable!()
            };
            assert_eq!(p.as_deref(), Some(path.as_path()));
            assert_eq!((size, at_least, max), (MAX_URDF_BYTES + 1, false, 16 << 20));
            for needle in [
                "is 16777217 bytes, over the limit of 16777216 bytes",
                "check that it is the right file",
            ] {
                assert!(message.contains(needle), "{message}");
            }
        }
        other => panic!("{:?}", other.map(|m| m.dof())),
    }
}

#[test]
fn text_over_the_size_limit_is_refused() {
    let xml = " ".repeat(MAX_URDF_BYTES as usize + 1);
    assert!(matches!(
        load_str(&xml),
        Err(RobotError::TooLarge { path: None, size, at_least: false, .. }) if size == MAX_URDF_BYTES + 1
    ));
}

#[test]
fn file_just_under_the_size_limit_loads_within_a_second() {
    let text = valid_2dof();
    let padding = MAX_URDF_BYTES as usize - text.len() - 1024;
    let xml = text.replace(
        "<link name=\"base\"/>",
        &format!("<link name=\"base\"/><!--{}-->", "x".repeat(padding)),
    );
    let path = scratch("just_under").join("robot.urdf");
    std::fs::write(&path, &xml).unwrap();
    assert_eq!(load_file(&path).unwrap().dof(), 2);
}

#[test]
fn deep_nesting_is_refused_at_once() {
    for (open, close) in [("<a>", "</a>"), ("<x:a>", "</x:a>")] {
        let nested = format!("{}{}", open.repeat(100_000), close.repeat(100_000));
        let xml = valid_2dof()
            .replace("<robot ", "<robot xmlns:x=\"http://example.com/x\" ")
            .replace(
                "<link name=\"base\"/>",
                &format!("<link name=\"base\">{nested}</link>"),
            );
        match load_str(&xml) {
            Err(RobotError::TooDeep { max, .. }) => assert_eq!(max, MAX_XML_DEPTH),
            other => panic!("{open}: {:?}", other.map(|m| m.dof())),
        }
    }
    // <robot> and <link> are levels 1 and 2: up to the limit loads, one more does not, as
    // with Pinocchio 4.1 (496 <a> load, 497 do not).
    let nest = |n: usize| {
        let nested = format!("{}{}", "<a>".repeat(n), "</a>".repeat(n));
        valid_2dof().replace(
            "<link name=\"base\"/>",
            &format!("<link name=\"base\">{nested}</link>"),
        )
    };
    assert_eq!(load_str(&nest(MAX_XML_DEPTH - 2)).unwrap().dof(), 2);
    assert!(matches!(
        load_str(&nest(MAX_XML_DEPTH - 1)),
        Err(RobotError::TooDeep { line: 3, .. })
    ));
}

#[test]
fn megabyte_attribute_values() {
    // A 1 MB link name is a name like any other.
    let name = "n".repeat(1 << 20);
    let xml = valid_2dof().replace("\"link2\"", &format!("\"{name}\""));
    let m = load_str(&xml).unwrap();
    assert_eq!(m.links[1].name, name);
    // An 8 MB number list is an error whose message stays short.
    let xyz = "0 ".repeat(4 << 20);
    let xml = valid_2dof().replacen("xyz=\"0 0 0.2\"", &format!("xyz=\"{xyz}\""), 1);
    match load_str(&xml) {
        Err(e @ RobotError::InvalidNumber { .. }) => {
            let message = e.to_string();
            assert!(message.len() < 400, "{} bytes", message.len());
            assert!(message.contains("... (8388608 bytes)"), "{message}");
        }
        other => panic!("{:?}", other.map(|m| m.dof())),
    }
}

#[test]
fn chain_of_5000_links_loads_within_a_second() {
    // Measured: 0.4-0.6 s of CPU per load of either (linear: 1.6 s for 20 000 links); the tree
    // is built without recursion, so depth costs no stack.
    let n = 5000;
    let m = load_str(&chain(n)).unwrap();
    assert_eq!(m.dof(), n);
    assert_eq!(m.joints[n - 1].name, format!("j{n}"));
    assert!(m
        .links
        .iter()
        .enumerate()
        .all(|(i, l)| l.parent == i.checked_sub(1)));
    // The same links as a star around the base.
    let mut star = String::from("<robot name=\"star\"><link name=\"l0\"/>");
    for i in 1..=n {
        star.push_str(&format!("<link name=\"l{i}\">{INERTIAL}</link>"));
        star.push_str(&revolute(&format!("j{i:05}"), "l0", &format!("l{i}")));
    }
    star.push_str("</robot>");
    let m = load_str(&star).unwrap();
    assert_eq!(m.dof(), n);
    assert!(m.links.iter().all(|l| l.parent.is_none()));
}

#[test]
fn cycle_of_5000_links_is_named_in_a_short_message() {
    let n = 5000;
    let closing = revolute("j0", &format!("l{n}"), "l0");
    let xml = chain(n).replace("</robot>", &format!("{closing}</robot>"));
    match load_str(&xml) {
        Err(e @ RobotError::Cycle { .. }) => {
            let message = e.to_string();
            assert!(message.contains("and 4991 more"), "{message}");
            assert!(message.len() < 400, "{} bytes", message.len());
            let RobotError::Cycle { links } = e else {
                unreachable!()
            };
            assert_eq!(links.len(), n + 1);
        }
        other => panic!("{:?}", other.map(|m| m.dof())),
    }
}
