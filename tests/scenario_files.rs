//! Scenario files (`recede track --config`, `--save-config`, a run's summary.json), user
//! registries (`--registry`, `$RECEDE_REGISTRY`) and `--home`.
mod common;

use common::{recede, repo};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("recede-scenario-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn summary(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// track.csv without its wall-clock column `step_us`: every other byte is the simulation's.
fn log_without_timing(dir: &Path) -> String {
    let text = std::fs::read_to_string(dir.join("track.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let timing = header.iter().position(|h| *h == "step_us").unwrap();
    text.lines()
        .map(|line| {
            line.split(',')
                .enumerate()
                .filter(|(i, _)| *i != timing)
                .map(|(_, f)| f)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn run_ok(args: &[&str]) -> String {
    let (ok, stdout, stderr) = recede(args);
    assert!(ok, "recede {args:?}: {stderr}");
    stdout
}

/// A run saved with --save-config, run again from that file and from its summary.json,
/// gives the same track.csv bit for bit (all but the wall-clock column), on the Panda through
/// Pinocchio, with a plant that differs from the model, the estimator, a push, noise, per-joint
/// weights, per-joint damping and rotor inertia, and a limit override.
#[test]
fn a_saved_scenario_runs_again_bit_for_bit() {
    let dir = scratch("rerun");
    let (first, file) = (dir.join("first"), dir.join("saved.toml"));
    run_ok(&[
        "track",
        "--robot",
        "panda",
        "--duration",
        "0.4",
        "--reference",
        "minjerk",
        "--mismatch",
        "1.1",
        "--offset-free",
        "--push",
        "panda_joint2=0.3@0.2",
        "--noise",
        "1e-5",
        "--w-position",
        "2e4,1e4,1e4,1e4,1e4,1e4,3e4",
        "--damping",
        "0.5,0,0,0,0,0,0.1",
        "--model-armature",
        "0,0,0,0,0,0,0.05",
        "--limit",
        "panda_joint1:effort=60,panda_joint1:velocity=1.5",
        "--out",
        path(&first),
        "--save-config",
        path(&file),
    ]);
    let text = std::fs::read_to_string(&file).unwrap();
    for line in [
        "robot = \"panda\"",
        "offset-free = true",
        "push = [\"panda_joint2=0.3@0.2\"]",
        "w-position = [20000.0, 10000.0, 10000.0, 10000.0, 10000.0, 10000.0, 30000.0]",
        "damping = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1]",
        "model-armature = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.05]",
        // Resolved from the registry and the defaults.
        "amplitude = 0.3",
        "ts = 0.005",
        "# Controller",
    ] {
        assert!(text.lines().any(|l| l == line), "no `{line}` in\n{text}");
    }
    // The run directory keeps the same file.
    assert_eq!(
        std::fs::read_to_string(first.join("scenario.toml")).unwrap(),
        text
    );
    let (again, from_summary) = (dir.join("again"), dir.join("from_summary"));
    run_ok(&["track", "--config", path(&file), "--out", path(&again)]);
    run_ok(&[
        "track",
        "--config",
        path(&first.join("summary.json")),
        "--out",
        path(&from_summary),
    ]);
    let log = log_without_timing(&first);
    assert!(log.lines().count() > 80, "{log}");
    assert_eq!(log_without_timing(&again), log);
    assert_eq!(log_without_timing(&from_summary), log);
    for run in [&again, &from_summary] {
        assert_eq!(summary(run)["scenario"], summary(&first)["scenario"]);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Flags given with --config replace its keys: a scalar, a repeatable flag, and a robot given
/// the other way (--urdf against the file's `robot`). Relative paths start at the file.
#[test]
fn flags_override_the_file_and_paths_start_at_it() {
    let dir = scratch("override");
    std::fs::create_dir_all(dir.join("arm")).unwrap();
    std::fs::copy(
        repo().join("robots/planar_2link.urdf"),
        dir.join("arm/two.urdf"),
    )
    .unwrap();
    let file = dir.join("arm/scenario.toml");
    std::fs::write(
        &file,
        "urdf = \"two.urdf\"\nduration = 0.1\nhorizon = 8\nts = 0.01\n\
         push = [\"joint1=0.1@0.05\", \"joint2=0.1@0.05\"]\ndelay = true\n\
         w_velocity = [20, 40]\nlock = {}\n",
    )
    .unwrap();
    let from_file: Value =
        serde_json::from_str(&run_ok(&["track", "--config", path(&file), "--json"])).unwrap();
    let s = &from_file["scenario"];
    assert_eq!(s["urdf"], path(&dir.join("arm/two.urdf")));
    assert_eq!(s["horizon"], 8);
    assert_eq!(s["ts"], 0.01);
    assert_eq!(s["delay"], true);
    assert_eq!(s["push"].as_array().unwrap().len(), 2);
    // snake_case keys name the same flags.
    assert_eq!(s["w-velocity"], serde_json::json!([20.0, 40.0]));

    let overridden: Value = serde_json::from_str(&run_ok(&[
        "track",
        "--config",
        path(&file),
        "--robot",
        "planar_2link",
        "--ts",
        "0.005",
        "--push",
        "joint1=0.2@0.05",
        "--delay=false",
        "--json",
    ]))
    .unwrap();
    let s = &overridden["scenario"];
    assert_eq!(s["robot"], "planar_2link");
    assert!(s.get("urdf").is_none(), "{s}");
    assert_eq!(s["ts"], 0.005);
    assert_eq!(s["horizon"], 8);
    assert_eq!(s["delay"], false);
    assert_eq!(s["push"], serde_json::json!(["joint1=0.2@0.05"]));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A key that is no flag, a value its flag refuses, a null and a file that names another
/// file are errors that name the file and the key.
#[test]
fn bad_scenario_files_are_errors_that_name_the_key() {
    let dir = scratch("errors");
    for (name, text, expected) in [
        (
            "typo.toml",
            "robot = \"planar_2link\"\nhorizn = 10\n",
            "key `horizn`: not a setting of `recede track` (did you mean `horizon`?)",
        ),
        (
            "value.toml",
            "robot = \"planar_2link\"\nts = \"fast\"\n",
            "key `ts`: invalid value 'fast' for --ts: `fast` is not a number",
        ),
        (
            "negative.toml",
            "robot = \"planar_2link\"\nhorizon = 0\n",
            "key `horizon`: invalid value '0' for --horizon",
        ),
        (
            "switch.toml",
            "robot = \"planar_2link\"\ndelay = 3\n",
            "key `delay`: invalid value '3' for --delay [possible values: true, false]",
        ),
        (
            "nested.toml",
            "robot = \"planar_2link\"\nconfig = \"other.toml\"\n",
            "key `config`: a scenario file cannot set --config",
        ),
        (
            "null.json",
            "{\"scenario\": {\"robot\": \"planar_2link\", \"ts\": null}}",
            "key `ts`: null is not a value",
        ),
        ("broken.toml", "ts = [\n", "is not valid TOML"),
    ] {
        let file = dir.join(name);
        std::fs::write(&file, text).unwrap();
        let (ok, _, stderr) = recede(&["track", "--config", path(&file)]);
        assert!(!ok, "{name} was accepted");
        assert!(
            stderr.contains(name) && stderr.contains(expected),
            "{name}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    let (ok, _, stderr) = recede(&["track", "--config", path(&dir.join("missing.toml"))]);
    assert!(
        !ok && stderr.contains("cannot read scenario file"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A URDF of one's own with an entry in a user registry runs with `--robot myarm` alone,
/// through `$RECEDE_REGISTRY` or `--registry`; the summary names the registry so that the
/// run reloads without either; an entry replaces a built-in one of the same name.
#[test]
fn a_user_registry_adds_robots_of_ones_own() {
    let dir = scratch("registry");
    std::fs::create_dir_all(dir.join("urdf")).unwrap();
    std::fs::copy(
        repo().join("robots/planar_2link.urdf"),
        dir.join("urdf/myarm.urdf"),
    )
    .unwrap();
    let registry = dir.join("robots.toml");
    std::fs::write(
        &registry,
        "[[robot]]\nname = \"myarm\"\ndescription = \"my planar arm\"\nsource = \"project\"\n\
         urdf = \"urdf/myarm.urdf\"\nhome = [0.2, 0.4]\n\
         reference = { amplitude = 0.1, frequency = 1.0 }\n",
    )
    .unwrap();
    let track = |env: Option<&Path>, extra: &[&str]| {
        let mut command = Command::new(env!("CARGO_BIN_EXE_recede"));
        command.env_remove("RECEDE_REGISTRY");
        if let Some(file) = env {
            command.env("RECEDE_REGISTRY", file);
        }
        command
            .args(["track", "--duration", "0.1", "--json"])
            .args(extra);
        let out = command.output().unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (ok, stdout, stderr) = track(Some(&registry), &["--robot", "myarm"]);
    assert!(ok, "{stderr}");
    let run: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(run["robot"], "myarm");
    assert_eq!(run["dof"], 2);
    assert_eq!(run["scenario"]["amplitude"], 0.1);
    assert_eq!(run["scenario"]["home"], serde_json::json!([0.2, 0.4]));
    let canonical = std::fs::canonicalize(&registry).unwrap();
    assert_eq!(
        std::fs::canonicalize(run["scenario"]["registry"].as_str().unwrap()).unwrap(),
        canonical
    );

    let (ok, stdout, stderr) = track(None, &["--robot", "myarm", "--registry", path(&registry)]);
    assert!(ok, "{stderr}");
    let by_flag: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(by_flag["max_torque_ratio"], run["max_torque_ratio"]);

    // Without it the name is unknown, and the error says where one's own robots go.
    let (ok, _, stderr) = track(None, &["--robot", "myarm"]);
    assert!(!ok);
    assert!(
        stderr.contains("unknown robot 'myarm'") && stderr.contains("--registry"),
        "{stderr}"
    );

    // The summary alone reruns it.
    let summary_file = dir.join("summary.json");
    std::fs::write(&summary_file, &stdout).unwrap();
    let (ok, again, stderr) = track(None, &["--config", path(&summary_file)]);
    assert!(ok, "{stderr}");
    let again: Value = serde_json::from_str(&again).unwrap();
    assert_eq!(again["scenario"], by_flag["scenario"]);

    // The user's entry replaces the built-in one of its name.
    std::fs::write(
        &registry,
        "[[robot]]\nname = \"planar_2link\"\ndescription = \"mine\"\nsource = \"project\"\n\
         urdf = \"urdf/myarm.urdf\"\nhome = [0.1, 0.1]\n\
         reference = { amplitude = 0.05, frequency = 1.0 }\n",
    )
    .unwrap();
    let (ok, stdout, stderr) = track(Some(&registry), &["--robot", "planar_2link"]);
    assert!(ok, "{stderr}");
    let replaced: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(replaced["scenario"]["amplitude"], 0.05);

    // A broken registry file is an error naming it.
    std::fs::write(&registry, "[[robot]]\nname = \"x\"\n").unwrap();
    let (ok, _, stderr) = track(Some(&registry), &["--robot", "x"]);
    assert!(!ok);
    assert!(
        stderr.contains("robots.toml") && stderr.contains("missing field"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `--home` moves the posture the reference centres on: the sine starts there.
#[test]
fn home_sets_the_posture_the_reference_centres_on() {
    let urdf = repo().join("robots/planar_2link.urdf");
    let run: Value = serde_json::from_str(&run_ok(&[
        "track",
        "--urdf",
        path(&urdf),
        "--home",
        "0.4,-0.7",
        "--duration",
        "0.05",
        "--json",
    ]))
    .unwrap();
    assert_eq!(run["scenario"]["home"], serde_json::json!([0.4, -0.7]));
    let dir = scratch("home");
    run_ok(&[
        "track",
        "--urdf",
        path(&urdf),
        "--home",
        "0.4,-0.7",
        "--duration",
        "0.05",
        "--out",
        path(&dir),
    ]);
    let text = std::fs::read_to_string(dir.join("track.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let first: Vec<&str> = text.lines().nth(1).unwrap().split(',').collect();
    for (joint, home) in [("joint1", 0.4), ("joint2", -0.7)] {
        let column = header
            .iter()
            .position(|h| *h == format!("q_ref_{joint}"))
            .unwrap();
        // sin(0) = 0: the reference starts at home.
        assert_eq!(first[column].parse::<f64>().unwrap(), home, "{joint}");
    }
    for (home, expected) in [
        ("0.1", "home has 1 values but the model has 2 joints"),
        (
            "0.1,9",
            "home position 9 of joint joint2 is outside its limits",
        ),
    ] {
        let (ok, _, stderr) = recede(&[
            "track",
            "--urdf",
            path(&urdf),
            "--home",
            home,
            "--duration",
            "0.05",
        ]);
        assert!(!ok && stderr.contains(expected), "{home}: {stderr}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// summary.json says what produced it: version, commit, time and machine.
#[test]
fn the_summary_is_stamped() {
    let run: Value = serde_json::from_str(&run_ok(&[
        "track",
        "--robot",
        "planar_2link",
        "--duration",
        "0.05",
        "--json",
    ]))
    .unwrap();
    let stamp = &run["recede"];
    assert_eq!(stamp["version"], env!("CARGO_PKG_VERSION"));
    let created = stamp["created_utc"].as_str().unwrap();
    assert_eq!(created.len(), "2026-01-01T00:00:00Z".len(), "{created}");
    assert!(
        created.ends_with('Z') && created.starts_with("20"),
        "{created}"
    );
    assert!(stamp["machine"]["cpus"].as_u64().unwrap() >= 1);
    assert_eq!(stamp["machine"]["os"], std::env::consts::OS);
    // Built from a checkout here: the commit is HEAD's.
    let head = Command::new("git")
        .args(["-C", path(&repo()), "rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    if let Some(head) = head {
        assert_eq!(stamp["commit"], head);
    }
    // With limits the QP solved every step, and the settings say so.
    assert_eq!(run["settings"]["solver"], "qp (riccati ipm)");
    assert_eq!(run["settings"]["qp_solver"], "ipm");
}
