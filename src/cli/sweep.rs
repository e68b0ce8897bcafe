//! `recede sweep FILE`: closed loops over a grid or a random design of scenario settings, on
//! worker processes, into one table.
//!
//! The file holds the base scenario and the axes:
//!
//! ```toml
//! [scenario]                             # keys of `recede track --config`
//! robot = "panda"
//! duration = 1.0
//! [sweep]
//! payload = [0, 1, 2, 3]                 # a grid axis: every value
//! mismatch = { uniform = [0.7, 1.3] }    # drawn: uniform, log-uniform or normal
//! samples = 250                          # draws per grid point
//! seed = 1
//! ```
//!
//! Scenario `i` is grid point `i / samples` (the grid axes in alphabetical order of their
//! keys, the first varying slowest) with draw `i % samples`, whose values come from stream `i` of the ChaCha8 generator of `seed`: the
//! table is the same for any number of workers. The Pinocchio bridge runs Python under one
//! GIL per process, so the workers are processes (this binary with `--worker`), each fed
//! scenario numbers on stdin and answering one JSON line per scenario.
use super::scenario_file;
use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use rand::{RngExt, SeedableRng};
use recede::setup::display_path;
use std::ffi::OsString;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};

#[derive(Debug, Args)]
pub struct SweepArgs {
    /// The sweep file (TOML): `[scenario]` the base scenario (keys of `recede track
    /// --config`), `[sweep]` the axes (`key = [values]`, `key = { uniform = [a, b] }`,
    /// `{ loguniform = [a, b] }`, `{ normal = [mean, sd] }`), `samples` and `seed`.
    #[arg(value_name = "FILE")]
    config: PathBuf,
    /// Directory for sweep.csv, sweep.parquet and robustness.png (created).
    #[arg(long, value_name = "DIR", required_unless_present = "worker")]
    out: Option<PathBuf>,
    /// Worker processes [default: the available cores]. A list (`1,2`) runs the sweep once
    /// per count, checks that the tables agree, and reports each wall time against the first.
    #[arg(long, value_name = "N,...", value_parser = parse_counts)]
    workers: Option<Counts>,
    /// Append the wall times to this benchmark record (markdown), as `recede bench --record`.
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// Also every scenario's trajectory (t, q, q_ref, v, v_ref, u per step) in
    /// trajectories.parquet (one robot only).
    #[arg(long)]
    save_trajectories: bool,
    /// Run scenarios whose numbers arrive on stdin (the parent's worker).
    #[arg(long, hide = true)]
    worker: bool,
}

/// How an axis takes its values.
#[derive(Debug, Clone, PartialEq)]
pub enum AxisValues {
    /// Every listed value, in turn.
    Grid(Vec<toml::Value>),
    Uniform(f64, f64),
    /// `exp` of a uniform draw between the logarithms.
    LogUniform(f64, f64),
    /// Mean and standard deviation.
    Normal(f64, f64),
}

/// One swept setting.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// The flag's long name.
    pub key: String,
    pub values: AxisValues,
}

/// A sweep file, read and checked.
#[derive(Debug, Clone)]
pub struct Design {
    pub base: toml::Table,
    pub axes: Vec<Axis>,
    /// Draws per grid point (1 without a drawn axis).
    pub samples: usize,
    pub seed: u64,
    /// Where relative paths in the file start.
    pub dir: PathBuf,
    /// The file, for messages.
    pub name: String,
}

/// Most scenarios of one sweep.
pub const MAX_SCENARIOS: usize = 10_000_000;

impl Design {
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read sweep file {}", path.display()))?;
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
            .to_path_buf();
        Self::parse(&text, dir, &format!("sweep file {}", path.display()))
    }

    pub fn parse(text: &str, dir: PathBuf, name: &str) -> Result<Self> {
        let mut file: toml::Table =
            toml::from_str(text).with_context(|| format!("{name} is not valid TOML"))?;
        let track = super::track::command();
        let base = match file.remove("scenario") {
            Some(toml::Value::Table(t)) => t,
            Some(_) => bail!("{name}: `scenario` must be a table of `recede track` settings"),
            None => toml::Table::new(),
        };
        let Some(toml::Value::Table(mut sweep)) = file.remove("sweep") else {
            bail!("{name}: no [sweep] table: list the settings to sweep there (e.g. payload = [0, 1, 2])");
        };
        if let Some(key) = file.keys().next() {
            bail!("{name}: unknown top-level key `{key}` (the file holds [scenario] and [sweep])");
        }
        scenario_file::flags(&base, &track, &dir, &format!("{name} [scenario]"))?;
        let number = |key: &str, v: &toml::Value| -> Result<f64> {
            v.as_float()
                .or_else(|| v.as_integer().map(|i| i as f64))
                .filter(|x| x.is_finite())
                .with_context(|| format!("{name}, [sweep] {key}: {v} is not a finite number"))
        };
        let mut count = |key: &str| -> Result<Option<u64>> {
            match sweep.remove(key) {
                None => Ok(None),
                Some(toml::Value::Integer(n)) if n >= 0 => Ok(Some(n as u64)),
                Some(v) => bail!("{name}, [sweep] {key}: {v} is not a count (an integer ≥ 0)"),
            }
        };
        let samples = count("samples")?;
        let seed = count("seed")?.unwrap_or(1);
        let mut axes = Vec::new();
        for (key, value) in &sweep {
            let long = key.replace('_', "-");
            let where_ = format!("{name}, [sweep] {key}");
            scenario_file::known_key(&track, key, &long, &format!("{name} [sweep]"))?;
            let values = match value {
                toml::Value::Array(items) if items.is_empty() => {
                    bail!("{where_}: an empty list sweeps nothing")
                }
                toml::Value::Array(items) => AxisValues::Grid(items.clone()),
                toml::Value::Table(t) if t.len() == 1 => {
                    let (kind, range) = t.iter().next().expect("one entry");
                    let pair = match range {
                        toml::Value::Array(p) if p.len() == 2 => {
                            [number(key, &p[0])?, number(key, &p[1])?]
                        }
                        _ => bail!("{where_}: {kind} takes two numbers, as [a, b]"),
                    };
                    match kind.as_str() {
                        "uniform" if pair[0] <= pair[1] => AxisValues::Uniform(pair[0], pair[1]),
                        "loguniform" if 0.0 < pair[0] && pair[0] <= pair[1] => {
                            AxisValues::LogUniform(pair[0], pair[1])
                        }
                        "normal" if pair[1] >= 0.0 => AxisValues::Normal(pair[0], pair[1]),
                        "uniform" | "loguniform" | "normal" => bail!(
                            "{where_}: {kind} = [{}, {}] is no range (uniform: a ≤ b; loguniform: 0 < a ≤ b; normal: sd ≥ 0)",
                            pair[0],
                            pair[1]
                        ),
                        other => bail!(
                            "{where_}: unknown distribution `{other}` (uniform, loguniform or normal)"
                        ),
                    }
                }
                other => bail!(
                    "{where_}: {other} is neither a list of values nor one distribution ({{ uniform = [a, b] }})"
                ),
            };
            axes.push(Axis { key: long, values });
        }
        if axes.is_empty() {
            bail!("{name}: [sweep] names no setting to sweep");
        }
        let drawn = axes
            .iter()
            .any(|a| !matches!(a.values, AxisValues::Grid(_)));
        let samples = match (samples, drawn) {
            (Some(0), _) => bail!("{name}, [sweep] samples: 0 draws make no scenario"),
            (Some(n), true) => n as usize,
            (None, true) => bail!(
                "{name}, [sweep]: drawn axes need `samples` (how many draws per grid point)"
            ),
            (Some(_), false) => bail!(
                "{name}, [sweep] samples: no axis is drawn (give one as {{ uniform = [a, b] }}, or leave samples out)"
            ),
            (None, false) => 1,
        };
        let design = Self {
            base,
            axes,
            samples,
            seed,
            dir,
            name: name.to_string(),
        };
        let total = design.len_checked()?;
        // Every grid value, and each drawn axis at one draw, through its flag's parser.
        for axis in &design.axes {
            let candidates = match &axis.values {
                AxisValues::Grid(items) => items.clone(),
                _ => vec![toml::Value::Float(design.draw_of(axis, 0))],
            };
            for value in candidates {
                let mut one = toml::Table::new();
                one.insert(axis.key.clone(), value);
                scenario_file::flags(&one, &track, &design.dir, &format!("{name} [sweep]"))?;
            }
        }
        let _ = total;
        Ok(design)
    }

    fn len_checked(&self) -> Result<usize> {
        let mut total = self.samples;
        for axis in &self.axes {
            if let AxisValues::Grid(items) = &axis.values {
                total = total.saturating_mul(items.len());
            }
        }
        if total > MAX_SCENARIOS {
            bail!(
                "{}: {total} scenarios, more than {MAX_SCENARIOS}: sweep fewer values",
                self.name
            );
        }
        Ok(total)
    }

    /// Number of scenarios.
    pub fn len(&self) -> usize {
        self.len_checked().unwrap_or(0)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The drawn value of `axis` for scenario `index`: stream `index` of the seed's
    /// generator, the drawn axes in alphabetical order.
    fn draw_of(&self, axis: &Axis, index: usize) -> f64 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(index as u64);
        let mut value = f64::NAN;
        for a in &self.axes {
            let x = match a.values {
                AxisValues::Grid(_) => continue,
                AxisValues::Uniform(lo, hi) => lo + (hi - lo) * rng.random::<f64>(),
                AxisValues::LogUniform(lo, hi) => {
                    (lo.ln() + (hi.ln() - lo.ln()) * rng.random::<f64>()).exp()
                }
                AxisValues::Normal(mean, sd) => {
                    // Box–Muller: two uniform draws per value.
                    let (u1, u2): (f64, f64) = (rng.random(), rng.random());
                    mean + sd * (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
                }
            };
            if a.key == axis.key {
                value = x;
            }
        }
        value
    }

    /// The swept values of scenario `index`, in axis order.
    pub fn parameters(&self, index: usize) -> Vec<(String, toml::Value)> {
        let mut grid = index / self.samples;
        let mut out: Vec<(String, toml::Value)> = Vec::with_capacity(self.axes.len());
        // The first axis varies slowest: peel the last grid axis off first.
        let mut picks = vec![0usize; self.axes.len()];
        for (i, axis) in self.axes.iter().enumerate().rev() {
            if let AxisValues::Grid(items) = &axis.values {
                picks[i] = grid % items.len();
                grid /= items.len();
            }
        }
        for (i, axis) in self.axes.iter().enumerate() {
            let value = match &axis.values {
                AxisValues::Grid(items) => items[picks[i]].clone(),
                _ => toml::Value::Float(self.draw_of(axis, index)),
            };
            out.push((axis.key.clone(), value));
        }
        out
    }

    /// The flags of scenario `index`: the base with the swept values over it.
    pub fn flags(&self, index: usize) -> Result<Vec<OsString>> {
        let mut table = self.base.clone();
        // A swept key replaces the base's, however either spells it.
        for (key, value) in self.parameters(index) {
            table.retain(|k, _| k.replace('_', "-") != key);
            table.insert(key, value);
        }
        let track = super::track::command();
        scenario_file::flags(&table, &track, &self.dir, &self.name)
    }
}

/// What one scenario gave: its figures, or why there are none. Fields left out of its JSON
/// take their defaults (no figures).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct Outcome {
    /// `ok`, `stopped` (diverged or a failed step; figures up to there), or `error` (no run).
    pub status: String,
    /// Why, for `stopped` and `error`.
    pub message: String,
    pub steps: usize,
    pub max_error_rad: Option<f64>,
    /// The largest per-joint RMS error.
    pub rms_error_rad: Option<f64>,
    pub max_torque_ratio: Option<f64>,
    pub limits_violated: bool,
    pub violations: usize,
    pub fallbacks: usize,
    pub constraint_active_steps: usize,
    pub step_us_median: Option<f64>,
    pub step_us_p99: Option<f64>,
    pub step_us_max: Option<f64>,
    /// With `--save-trajectories`: per step t, and per joint q, q_ref, v, v_ref, u.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trajectory: Option<Trajectory>,
}

/// A scenario's trajectory, per step.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Trajectory {
    pub joints: Vec<String>,
    pub t: Vec<f64>,
    /// `[q, q_ref, v, v_ref, u]`, each per step per joint.
    pub series: [Vec<Vec<f64>>; 5],
}

/// The figures a row shows, NaN as missing.
fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// Runs scenario `index` of `design`.
pub fn run_one(design: &Design, index: usize, trajectory: bool) -> Outcome {
    let outcome = design
        .flags(index)
        .and_then(|flags| super::track::run_quietly(&flags));
    match outcome {
        Err(e) => Outcome {
            status: "error".into(),
            message: super::describe(&e),
            ..Outcome::default()
        },
        Ok((robot, log, s)) => Outcome {
            status: if s.stopped.is_some() { "stopped" } else { "ok" }.into(),
            message: s
                .stopped
                .as_ref()
                .map(|x| x.message.clone())
                .unwrap_or_default(),
            steps: log.t.len(),
            max_error_rad: finite(s.max_tracking_error_rad),
            rms_error_rad: finite(
                s.rms_tracking_error_rad
                    .iter()
                    .copied()
                    .fold(f64::NEG_INFINITY, f64::max),
            ),
            max_torque_ratio: finite(s.max_torque_ratio),
            limits_violated: s.limits_violated,
            violations: s.violations.len(),
            fallbacks: s.fallback_count,
            constraint_active_steps: s.constraint_active_steps,
            step_us_median: finite(s.step_time_us.median),
            step_us_p99: finite(s.step_time_us.p99),
            step_us_max: finite(s.step_time_us.max),
            trajectory: trajectory.then(|| Trajectory {
                joints: robot
                    .model
                    .joint_names()
                    .iter()
                    .map(|j| j.to_string())
                    .collect(),
                t: log.t.clone(),
                series: [&log.q, &log.q_ref, &log.v, &log.v_ref, &log.u]
                    .map(|x| x.iter().map(|v| v.iter().copied().collect()).collect()),
            }),
        },
    }
}

pub fn run(args: SweepArgs) -> Result<()> {
    let design = Design::read(&args.config)?;
    if args.worker {
        return serve(&design, args.save_trajectories);
    }
    let out = args.out.clone().expect("clap requires --out");
    if out.is_file() {
        bail!("--out {}: is a file; give a directory", display_path(&out));
    }
    if args.save_trajectories
        && design
            .axes
            .iter()
            .any(|a| a.key == "robot" || a.key == "urdf")
    {
        bail!("--save-trajectories: the sweep changes the robot, whose joints name the columns; sweep one robot at a time");
    }
    let total = design.len();
    let counts: Vec<usize> = match &args.workers {
        Some(list) => list.0.clone(),
        None => vec![std::thread::available_parallelism().map_or(1, |n| n.get())],
    };
    let mut report = Vec::new();
    let mut first: Option<(usize, f64, Vec<Outcome>)> = None;
    let mut outcomes = Vec::new();
    for &requested in &counts {
        let workers = requested.min(total).max(1);
        let started = std::time::Instant::now();
        outcomes = run_workers(&args.config, &design, workers, args.save_trajectories)?;
        let wall = started.elapsed().as_secs_f64();
        let count = |status: &str| outcomes.iter().filter(|o| o.status == status).count();
        let violated = outcomes.iter().filter(|o| o.limits_violated).count();
        let mut line = format!(
            "{total} scenarios on {workers} worker{} in {wall:.1} s: {} ok, {} stopped, {} errors; limits exceeded in {violated}",
            if workers == 1 { "" } else { "s" },
            count("ok"),
            count("stopped"),
            count("error"),
        );
        match &first {
            None => first = Some((workers, wall, outcomes.clone())),
            Some((base_workers, base_wall, base)) => {
                // The same table whatever the workers: every figure but the step times.
                let same = base.len() == outcomes.len()
                    && base.iter().zip(&outcomes).all(|(a, b)| same_figures(a, b));
                if !same {
                    bail!("the table on {workers} workers differs from the one on {base_workers}");
                }
                line += &format!(
                    " ({:.3}× the wall time on {base_workers}, the same table)",
                    wall / base_wall
                );
            }
        }
        outln!("{line}")?;
        report.push(line);
    }
    write_results(&design, &outcomes, &out)?;
    let mut errors: Vec<f64> = outcomes.iter().filter_map(|o| o.max_error_rad).collect();
    errors.sort_by(f64::total_cmp);
    if let (Some(best), Some(worst)) = (errors.first(), errors.last()) {
        let line = format!(
            "  max tracking error: median {:.3e} rad, worst {:.3e} rad (best {:.3e})",
            errors[errors.len() / 2],
            worst,
            best
        );
        outln!("{line}")?;
        report.push(line);
    }
    outln!(
        "  results: {}/ (sweep.csv, sweep.parquet, robustness.png{})",
        display_path(&out),
        if args.save_trajectories {
            ", trajectories.parquet"
        } else {
            ""
        }
    )?;
    if let Some(file) = &args.record {
        super::bench::record(file, &report)
            .with_context(|| format!("--record: writing {}", file.display()))?;
    }
    Ok(())
}

/// Two outcomes alike in everything but the step times (wall clock).
fn same_figures(a: &Outcome, b: &Outcome) -> bool {
    let timeless = |o: &Outcome| Outcome {
        step_us_median: None,
        step_us_p99: None,
        step_us_max: None,
        ..o.clone()
    };
    timeless(a) == timeless(b)
}

/// Worker counts, `1,2,4`.
#[derive(Debug, Clone)]
pub struct Counts(pub Vec<usize>);

fn parse_counts(text: &str) -> Result<Counts, String> {
    let counts = text
        .split(',')
        .map(|c| match c.trim().parse::<usize>() {
            Ok(n) if (1..=256).contains(&n) => Ok(n),
            _ => Err(format!("`{c}` is not a number of workers (1 to 256)")),
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Counts(counts))
}

/// Writes the results of `design` into `out` (created): sweep.csv, sweep.parquet,
/// robustness.png, and trajectories.parquet when the outcomes carry trajectories. Each file
/// is written whole or not at all.
pub fn write_results(design: &Design, outcomes: &[Outcome], out: &Path) -> Result<()> {
    if outcomes.len() != design.len() {
        bail!(
            "{} outcomes for the {} scenarios of {}",
            outcomes.len(),
            design.len(),
            design.name
        );
    }
    if out.is_file() {
        bail!("{}: is a file; give a directory", display_path(out));
    }
    std::fs::create_dir_all(out)
        .with_context(|| format!("{}: cannot create it", display_path(out)))?;
    let table = Table::new(design, outcomes);
    write_atomically(&out.join("sweep.csv"), |path| table.write_csv(path))?;
    write_atomically(&out.join("sweep.parquet"), |path| table.write_parquet(path))?;
    if outcomes.iter().any(|o| o.trajectory.is_some()) {
        write_atomically(&out.join("trajectories.parquet"), |path| {
            write_trajectories(path, outcomes)
        })?;
    }
    write_atomically(&out.join("robustness.png"), |path| {
        robustness_plot(path, design, outcomes).map_err(|e| anyhow::anyhow!("{e}"))
    })
}

/// The worker: one scenario number per stdin line, one JSON line of its outcome back.
fn serve(design: &Design, trajectory: bool) -> Result<()> {
    let stdin = std::io::stdin();
    let mut stdout = std::io::stdout().lock();
    for line in stdin.lock().lines() {
        let line = line?;
        let index: usize = line
            .trim()
            .parse()
            .with_context(|| format!("worker: `{line}` is no scenario number"))?;
        let outcome = if index < design.len() {
            run_one(design, index, trajectory)
        } else {
            Outcome {
                status: "error".into(),
                message: format!("no scenario {index}"),
                ..Outcome::default()
            }
        };
        serde_json::to_writer(&mut stdout, &outcome)?;
        stdout.write_all(b"\n")?;
        stdout.flush()?;
    }
    Ok(())
}

struct Worker {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
}

impl Worker {
    fn spawn(config: &Path, trajectory: bool) -> Result<Self> {
        let exe = std::env::current_exe().context("cannot find the recede executable")?;
        let mut command = Command::new(exe);
        command.arg("sweep").arg(config).arg("--worker");
        if trajectory {
            command.arg("--save-trajectories");
        }
        let mut child = command
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .context("cannot start a worker process")?;
        let stdin = child.stdin.take().expect("piped stdin");
        let stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
        Ok(Self {
            child,
            stdin,
            stdout,
        })
    }

    /// Scenario `index` on this worker; `Err` when the process is gone.
    fn run(&mut self, index: usize) -> std::io::Result<Outcome> {
        writeln!(self.stdin, "{index}")?;
        self.stdin.flush()?;
        let mut line = String::new();
        if self.stdout.read_line(&mut line)? == 0 {
            return Err(std::io::Error::new(
                std::io::ErrorKind::UnexpectedEof,
                "the worker exited",
            ));
        }
        serde_json::from_str(&line).map_err(std::io::Error::other)
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Every scenario of `design` on `workers` processes, fed one at a time from a shared
/// counter; a worker that dies leaves its scenario as an error row and is replaced.
fn run_workers(
    config: &Path,
    design: &Design,
    workers: usize,
    trajectory: bool,
) -> Result<Vec<Outcome>> {
    let total = design.len();
    let config = std::path::absolute(config)?;
    let next = std::sync::atomic::AtomicUsize::new(0);
    let (send, receive) = std::sync::mpsc::channel::<(usize, Outcome)>();
    let bar = ProgressBar::new(total as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "sweep [{bar:40}] {pos}/{len} scenarios, {per_sec}, ETA {eta} {msg}",
        )
        .map(|s| s.progress_chars("=> "))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut outcomes: Vec<Option<Outcome>> = vec![None; total];
    std::thread::scope(|scope| -> Result<()> {
        let mut handles = Vec::new();
        for _ in 0..workers {
            let send = send.clone();
            let (next, config) = (&next, &config);
            handles.push(scope.spawn(move || -> Result<()> {
                let mut worker = Worker::spawn(config, trajectory)?;
                loop {
                    let index = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    if index >= total {
                        return Ok(());
                    }
                    let outcome = match worker.run(index) {
                        Ok(outcome) => outcome,
                        Err(e) => {
                            let status = worker.child.wait().ok();
                            worker = Worker::spawn(config, trajectory)?;
                            Outcome {
                                status: "error".into(),
                                message: format!(
                                    "the worker running it failed ({e}{})",
                                    status.map(|s| format!(", {s}")).unwrap_or_default()
                                ),
                                ..Outcome::default()
                            }
                        }
                    };
                    if send.send((index, outcome)).is_err() {
                        return Ok(());
                    }
                }
            }));
        }
        drop(send);
        let mut failed = 0usize;
        for (index, outcome) in receive {
            if outcome.status != "ok" {
                failed += 1;
                bar.set_message(format!("({failed} not ok)"));
            }
            outcomes[index] = Some(outcome);
            bar.inc(1);
        }
        for handle in handles {
            handle
                .join()
                .map_err(|_| anyhow::anyhow!("a worker thread panicked"))??;
        }
        Ok(())
    })?;
    bar.finish_and_clear();
    outcomes
        .into_iter()
        .enumerate()
        .map(|(i, o)| o.with_context(|| format!("scenario {i} got no result")))
        .collect()
}

/// [`recede::output::write_whole`], the error naming the file.
fn write_atomically(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    recede::output::write_whole(path, write)
        .with_context(|| format!("writing {}", display_path(path)))
}

/// One column of the table.
enum Column {
    Int(Vec<i64>),
    Float(Vec<f64>),
    Bool(Vec<bool>),
    Text(Vec<String>),
}

/// The result table: one row per scenario, its swept values, then its figures.
struct Table {
    names: Vec<String>,
    columns: Vec<Column>,
}

impl Table {
    fn new(design: &Design, outcomes: &[Outcome]) -> Self {
        let mut names = vec!["index".to_string()];
        let mut columns = vec![Column::Int((0..outcomes.len() as i64).collect())];
        let parameters: Vec<Vec<(String, toml::Value)>> =
            (0..outcomes.len()).map(|i| design.parameters(i)).collect();
        for (a, axis) in design.axes.iter().enumerate() {
            names.push(axis.key.replace('-', "_"));
            let values: Vec<&toml::Value> = parameters.iter().map(|p| &p[a].1).collect();
            let numbers: Option<Vec<f64>> = values
                .iter()
                .map(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
                .collect();
            columns.push(match numbers {
                Some(x) => Column::Float(x),
                None => Column::Text(
                    values
                        .iter()
                        .map(|v| match v {
                            toml::Value::String(s) => s.clone(),
                            other => other.to_string(),
                        })
                        .collect(),
                ),
            });
        }
        let text = |f: fn(&Outcome) -> &String| {
            Column::Text(outcomes.iter().map(|o| f(o).clone()).collect())
        };
        let float = |f: fn(&Outcome) -> Option<f64>| {
            Column::Float(outcomes.iter().map(|o| f(o).unwrap_or(f64::NAN)).collect())
        };
        let int =
            |f: fn(&Outcome) -> usize| Column::Int(outcomes.iter().map(|o| f(o) as i64).collect());
        let figures: Vec<(&str, Column)> = vec![
            ("status", text(|o| &o.status)),
            ("message", text(|o| &o.message)),
            ("steps", int(|o| o.steps)),
            ("max_error_rad", float(|o| o.max_error_rad)),
            ("rms_error_rad", float(|o| o.rms_error_rad)),
            ("max_torque_ratio", float(|o| o.max_torque_ratio)),
            (
                "limits_violated",
                Column::Bool(outcomes.iter().map(|o| o.limits_violated).collect()),
            ),
            ("violations", int(|o| o.violations)),
            ("fallbacks", int(|o| o.fallbacks)),
            (
                "constraint_active_steps",
                int(|o| o.constraint_active_steps),
            ),
            ("step_us_median", float(|o| o.step_us_median)),
            ("step_us_p99", float(|o| o.step_us_p99)),
            ("step_us_max", float(|o| o.step_us_max)),
        ];
        for (name, column) in figures {
            names.push(name.into());
            columns.push(column);
        }
        Self { names, columns }
    }

    fn rows(&self) -> usize {
        match self.columns.first() {
            Some(Column::Int(v)) => v.len(),
            _ => 0,
        }
    }

    fn write_csv(&self, path: &Path) -> Result<()> {
        let mut csv = csv::Writer::from_path(path)?;
        csv.write_record(&self.names)?;
        for r in 0..self.rows() {
            let row: Vec<String> = self
                .columns
                .iter()
                .map(|c| match c {
                    Column::Int(v) => v[r].to_string(),
                    // Shortest digits that read back as the same number.
                    Column::Float(v) => format!("{:?}", v[r]),
                    Column::Bool(v) => v[r].to_string(),
                    Column::Text(v) => v[r].clone(),
                })
                .collect();
            csv.write_record(&row)?;
        }
        csv.flush()?;
        Ok(())
    }

    fn write_parquet(&self, path: &Path) -> Result<()> {
        let fields: Vec<String> = self
            .names
            .iter()
            .zip(&self.columns)
            .map(|(name, c)| match c {
                Column::Int(_) => format!("REQUIRED INT64 {name};"),
                Column::Float(_) => format!("REQUIRED DOUBLE {name};"),
                Column::Bool(_) => format!("REQUIRED BOOLEAN {name};"),
                Column::Text(_) => format!("REQUIRED BYTE_ARRAY {name} (UTF8);"),
            })
            .collect();
        let columns: Vec<ParquetColumn<'_>> = self
            .columns
            .iter()
            .map(|c| match c {
                Column::Int(v) => ParquetColumn::Int(v),
                Column::Float(v) => ParquetColumn::Float(v),
                Column::Bool(v) => ParquetColumn::Bool(v),
                Column::Text(v) => ParquetColumn::Text(v),
            })
            .collect();
        write_parquet_file(path, "sweep", &fields.join(" "), &columns)
    }
}

/// A borrowed column for the Parquet writer.
enum ParquetColumn<'a> {
    Int(&'a [i64]),
    Float(&'a [f64]),
    Bool(&'a [bool]),
    Text(&'a [String]),
}

fn write_parquet_file(
    path: &Path,
    message: &str,
    fields: &str,
    columns: &[ParquetColumn<'_>],
) -> Result<()> {
    use parquet::data_type::{BoolType, ByteArray, ByteArrayType, DoubleType, Int64Type};
    use parquet::file::properties::WriterProperties;
    use parquet::file::writer::SerializedFileWriter;
    let schema = std::sync::Arc::new(parquet::schema::parser::parse_message_type(&format!(
        "message {message} {{ {fields} }}"
    ))?);
    let file = std::fs::File::create(path)?;
    let properties = std::sync::Arc::new(
        WriterProperties::builder()
            .set_created_by(format!("recede {}", env!("CARGO_PKG_VERSION")))
            .build(),
    );
    let mut writer = SerializedFileWriter::new(file, schema, properties)?;
    let mut group = writer.next_row_group()?;
    let mut columns = columns.iter();
    while let Some(mut column) = group.next_column()? {
        match columns.next().context("fewer columns than the schema")? {
            ParquetColumn::Int(v) => {
                column.typed::<Int64Type>().write_batch(v, None, None)?;
            }
            ParquetColumn::Float(v) => {
                column.typed::<DoubleType>().write_batch(v, None, None)?;
            }
            ParquetColumn::Bool(v) => {
                column.typed::<BoolType>().write_batch(v, None, None)?;
            }
            ParquetColumn::Text(v) => {
                let bytes: Vec<ByteArray> = v.iter().map(|s| ByteArray::from(s.as_str())).collect();
                column
                    .typed::<ByteArrayType>()
                    .write_batch(&bytes, None, None)?;
            }
        }
        column.close()?;
    }
    group.close()?;
    writer.close()?;
    Ok(())
}

/// trajectories.parquet: one row per step of every scenario that ran, `index`, `step`, `t`
/// and per joint `q_<joint>`, `q_ref_<joint>`, `v_<joint>`, `v_ref_<joint>`, `u_<joint>`.
fn write_trajectories(path: &Path, outcomes: &[Outcome]) -> Result<()> {
    let Some(joints) = outcomes
        .iter()
        .find_map(|o| o.trajectory.as_ref().map(|t| t.joints.clone()))
    else {
        bail!("no scenario ran, so there is no trajectory to write");
    };
    let (mut index, mut step, mut t) = (Vec::new(), Vec::new(), Vec::new());
    let mut series: Vec<Vec<f64>> = vec![Vec::new(); 5 * joints.len()];
    for (i, o) in outcomes.iter().enumerate() {
        let Some(trajectory) = &o.trajectory else {
            continue;
        };
        for (k, &time) in trajectory.t.iter().enumerate() {
            index.push(i as i64);
            step.push(k as i64);
            t.push(time);
            for (s, per_step) in trajectory.series.iter().enumerate() {
                for j in 0..joints.len() {
                    series[s * joints.len() + j].push(per_step[k][j]);
                }
            }
        }
    }
    let mut fields = vec![
        "REQUIRED INT64 index;".to_string(),
        "REQUIRED INT64 step;".into(),
        "REQUIRED DOUBLE t;".into(),
    ];
    for prefix in ["q", "q_ref", "v", "v_ref", "u"] {
        for j in &joints {
            fields.push(format!("REQUIRED DOUBLE {prefix}_{};", column_name(j)));
        }
    }
    let mut columns = vec![
        ParquetColumn::Int(&index),
        ParquetColumn::Int(&step),
        ParquetColumn::Float(&t),
    ];
    columns.extend(series.iter().map(|s| ParquetColumn::Float(s)));
    write_parquet_file(path, "trajectories", &fields.join(" "), &columns)
}

/// A joint name as a column name: letters, digits and `_`.
fn column_name(joint: &str) -> String {
    joint
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect()
}

/// An axis as a plot labels it: the setting and its unit.
fn axis_label(key: &str) -> String {
    let unit = match key {
        "mismatch" => "× mass",
        "payload" => "kg",
        "damping" | "model-damping" => "N·m·s/rad",
        "friction" | "model-friction" | "bias" | "random-disturbance" | "torque-rate" => "N·m",
        "armature" | "model-armature" => "kg·m²",
        "noise" | "encoder-noise" | "encoder-resolution" | "offset" | "amplitude" => "rad",
        "kf-position-noise" => "rad",
        "kf-velocity-noise" => "rad/s",
        "kf-acceleration-noise" => "rad/s²",
        "kf-disturbance-rate" => "rad/s²/√s",
        "frequency" => "Hz",
        "ts" | "duration" | "step-time" | "settle-time" | "qp-time-limit" => "s",
        "horizon" | "substeps" | "qp-iterations" | "sqp-iterations" => "steps",
        "limit-margin" => "fraction of the limit",
        _ => return key.to_string(),
    };
    format!("{key} [{unit}]")
}

/// robustness.png: per numeric swept setting, each scenario's max tracking error against
/// its value; scenarios past a limit and those that did not finish marked apart.
fn robustness_plot(path: &Path, design: &Design, outcomes: &[Outcome]) -> recede::plot::PlotResult {
    let mut panels = Vec::new();
    for (a, axis) in design.axes.iter().enumerate() {
        let xs: Option<Vec<f64>> = (0..outcomes.len())
            .map(|i| {
                let v = &design.parameters(i)[a].1;
                v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
            })
            .collect();
        let Some(xs) = xs else {
            continue;
        };
        let mut classes: [Vec<(f64, f64)>; 3] = Default::default();
        for (o, &x) in outcomes.iter().zip(&xs) {
            match (o.status.as_str(), o.max_error_rad) {
                ("ok", Some(e)) if !o.limits_violated => classes[0].push((x, e.max(1e-12))),
                ("ok", Some(e)) => classes[1].push((x, e.max(1e-12))),
                // Shorter than the settle time: no error to show.
                ("ok", None) => {}
                _ => classes[2].push((x, f64::NAN)),
            }
        }
        panels.push(recede::plot::ScatterPanel {
            x_label: axis_label(&axis.key),
            y_label: "max tracking error [rad]".into(),
            groups: vec![
                ("within limits".into(), classes[0].clone(), 0),
                ("a limit exceeded".into(), classes[1].clone(), 3),
                ("did not finish".into(), classes[2].clone(), 7),
            ],
        });
    }
    if panels.is_empty() {
        return Err("no numeric setting swept: nothing to plot against".into());
    }
    recede::plot::scatter(
        path,
        &format!(
            "{} scenarios: max tracking error after the settle time",
            outcomes.len()
        ),
        &panels,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn design(text: &str) -> Result<Design> {
        Design::parse(text, PathBuf::from("."), "sweep file s.toml")
    }

    #[test]
    fn a_grid_varies_its_first_axis_slowest() {
        let d = design(
            "[scenario]\nrobot = 'planar_2link'\n[sweep]\npayload = [0, 1]\nmismatch = [0.9, 1.0, 1.1]\n",
        )
        .unwrap();
        assert_eq!(d.len(), 6);
        let values: Vec<String> = (0..6)
            .map(|i| {
                let p = d.parameters(i);
                format!("{}/{}", p[0].1, p[1].1)
            })
            .collect();
        // The axes in alphabetical order: mismatch before payload.
        assert_eq!(
            values,
            ["0.9/0", "0.9/1", "1.0/0", "1.0/1", "1.1/0", "1.1/1"]
        );
    }

    #[test]
    fn draws_depend_on_the_seed_and_the_scenario_only() {
        let text =
            "[sweep]\nmismatch = { uniform = [0.7, 1.3] }\nnoise = { loguniform = [1e-6, 1e-4] }\n\
                    payload = [0, 2]\nsamples = 50\nseed = 7\n";
        let (a, b) = (design(text).unwrap(), design(text).unwrap());
        assert_eq!(a.len(), 100);
        for i in [0, 1, 49, 50, 99] {
            assert_eq!(a.parameters(i), b.parameters(i));
        }
        let draws: Vec<f64> = (0..100)
            .map(|i| a.parameters(i)[0].1.as_float().unwrap())
            .collect();
        assert!(draws.iter().all(|x| (0.7..=1.3).contains(x)));
        let mean = draws.iter().sum::<f64>() / 100.0;
        // 100 uniform draws: the mean is within 4 standard errors (0.17 / 10) of 1.
        assert!((mean - 1.0).abs() < 0.07, "{mean}");
        let noise: Vec<f64> = (0..100)
            .map(|i| a.parameters(i)[1].1.as_float().unwrap())
            .collect();
        assert!(noise.iter().all(|x| (1e-6..=1e-4).contains(x)));
        let other = design(&text.replace("seed = 7", "seed = 8")).unwrap();
        assert_ne!(other.parameters(3), a.parameters(3));
    }

    #[test]
    fn bad_sweep_files_name_the_key() {
        for (text, expected) in [
            (
                "[sweep]\nhorizn = [10]\n",
                "key `horizn`: not a setting of `recede track` (did you mean `horizon`?)",
            ),
            (
                "[sweep]\nts = ['fast']\n",
                "key `ts`: invalid value 'fast' for --ts",
            ),
            (
                "[sweep]\nmismatch = { uniform = [1.3, 0.7] }\nsamples = 3\n",
                "uniform = [1.3, 0.7] is no range",
            ),
            (
                "[sweep]\nmismatch = { gauss = [1, 0.1] }\nsamples = 3\n",
                "unknown distribution `gauss`",
            ),
            (
                "[sweep]\nmismatch = { uniform = [0.7, 1.3] }\n",
                "drawn axes need `samples`",
            ),
            (
                "[sweep]\npayload = [0, 1]\nsamples = 4\n",
                "no axis is drawn",
            ),
            ("[sweep]\npayload = []\n", "an empty list sweeps nothing"),
            ("[scenario]\nrobot = 'planar_2link'\n", "no [sweep] table"),
            ("[sweep]\n", "names no setting to sweep"),
            (
                "[sweep]\npayload = [0]\n[other]\n",
                "unknown top-level key `other`",
            ),
        ] {
            let message = format!("{:#}", design(text).unwrap_err());
            assert!(
                message.contains("s.toml") && message.contains(expected),
                "{text}: {message}"
            );
        }
    }
}
