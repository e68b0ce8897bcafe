//! The module's functions: `robots`, `track`, `linearize`, `linearize_trajectory`, `lesson`.
use crate::convert::{
    array1, array1_slice, array2, error, stack_matrices, stack_rows, to_python, vector, OrRaise,
};
use crate::reference::PyReference;
use crate::robot::PyRobot;
use crate::tracker::{choice, Settings};
use nalgebra::DVector;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use recede::lesson::{LessonSettings, Terminal as LessonTerminal};
use recede::setup::{check_memory, pinocchio_data_bytes};
use recede::track::{
    reference_nominal, run_tracking_until, sample_reference, ReferenceKind, Scenario, MAX_ARMATURE,
    MAX_TORQUE,
};
use recede_robot::Dynamics;
use recede_track::estimator::FilterNoise;
use recede_track::Estimate;
use std::ops::ControlFlow;
use std::path::PathBuf;

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(robots, m)?)?;
    m.add_function(wrap_pyfunction!(track, m)?)?;
    m.add_function(wrap_pyfunction!(linearize, m)?)?;
    m.add_function(wrap_pyfunction!(linearize_trajectory, m)?)?;
    m.add_function(wrap_pyfunction!(lesson, m)?)?;
    Ok(())
}

/// Names of the registry robots (`recede robots`), with those of `$RECEDE_REGISTRY`'s file.
#[pyfunction]
fn robots() -> PyResult<Vec<String>> {
    let registry = recede_robot::Registry::active(None).or_raise()?;
    Ok(registry.robots().iter().map(|r| r.name.clone()).collect())
}

/// Keyword arguments, taken one by one; what is left at the end is an unknown keyword.
struct Keywords<'py> {
    dict: Option<Bound<'py, PyDict>>,
    accepted: &'static [&'static str],
    function: &'static str,
}

impl<'py> Keywords<'py> {
    fn new(
        kwargs: Option<&Bound<'py, PyDict>>,
        function: &'static str,
        accepted: &'static [&'static str],
    ) -> PyResult<Self> {
        let dict = kwargs.map(|d| d.copy()).transpose()?;
        if let Some(d) = &dict {
            for key in d.keys() {
                let key: String = key.extract()?;
                if !accepted.contains(&key.as_str()) {
                    return Err(error(format!(
                        "{function}: unknown keyword {key:?}; accepted: {}",
                        accepted.join(", ")
                    )));
                }
            }
        }
        Ok(Self {
            dict,
            accepted,
            function,
        })
    }

    fn raw(&self, key: &str) -> PyResult<Option<Bound<'py, PyAny>>> {
        debug_assert!(self.accepted.contains(&key), "{key} is not declared");
        match &self.dict {
            Some(d) => Ok(d.get_item(key)?.filter(|v| !v.is_none())),
            None => Ok(None),
        }
    }

    fn get<T: for<'a> FromPyObject<'a, 'py>>(&self, key: &str) -> PyResult<Option<T>> {
        match self.raw(key)? {
            Some(v) => v.extract::<T>().map(Some).map_err(|_| {
                error(format!(
                    "{}: {key} = {}: wrong type ({})",
                    self.function,
                    v.repr().map(|r| r.to_string()).unwrap_or_default(),
                    v.get_type()
                        .name()
                        .map(|n| n.to_string())
                        .unwrap_or_default()
                ))
            }),
            None => Ok(None),
        }
    }

    fn or<T: for<'a> FromPyObject<'a, 'py>>(&self, key: &str, default: T) -> PyResult<T> {
        Ok(self.get(key)?.unwrap_or(default))
    }
}

const TRACK_KEYWORDS: &[&str] = &[
    "duration",
    "ts",
    "horizon",
    "reference",
    "reference_csv",
    "amplitude",
    "frequency",
    "offset",
    "mismatch",
    "payload",
    "damping",
    "friction",
    "armature",
    "model_armature",
    "model_damping",
    "model_friction",
    "encoder_resolution",
    "encoder_noise",
    "delay",
    "model_delay",
    "bias",
    "disturbance",
    "random_disturbance",
    "noise",
    "seed",
    "solver",
    "constraints",
    "first_stage",
    "terminal",
    "w_position",
    "w_velocity",
    "w_torque",
    "prefetch",
    "open_loop",
    "no_defect",
    "substeps",
    "limit_margin",
    "torque_rate",
    "qp_solver",
    "qp_iterations",
    "qp_time_limit",
    "settle_time",
    "offset_free",
    "estimate_armature",
    "measure",
    "kf_position_noise",
    "kf_velocity_noise",
    "kf_acceleration_noise",
    "kf_disturbance_rate",
    "linearize",
    "sqp_tolerance",
    "sqp_iterations",
    "plan_defect",
    "step_time",
    "push",
    "progress",
];

const QP_SOLVERS: &[(&str, (recede_track::QpSolver, recede_track::QpFormulation))] = &[
    (
        "ipm",
        (
            recede_track::QpSolver::InteriorPoint,
            recede_track::QpFormulation::Sparse,
        ),
    ),
    (
        "clarabel",
        (
            recede_track::QpSolver::Clarabel,
            recede_track::QpFormulation::Sparse,
        ),
    ),
    (
        "clarabel-condensed",
        (
            recede_track::QpSolver::Clarabel,
            recede_track::QpFormulation::Condensed,
        ),
    ),
];

/// `recede track` in-process: the simulated closed loop (RK4 on the full nonlinear
/// dynamics), with the keywords of its flags (`_` for `-`). `reference` is `"sine"`,
/// `"minjerk"` or a `Reference`; `progress` a callable `progress(k, steps)` called every
/// 1 % of the run. Returns the arrays `t (K,)`, `q (K, nv)`, `q_ref (K, nv)` (joint
/// coordinates), `v (K, nv)`, `u (K, nv)`, `step_us (K,)` and `summary` (the keys of
/// `summary.json`; `summary["completed"]` says whether the run reached its end, and
/// `summary["stopped"]` why not, `summary["estimator"]` the estimator's errors). With an
/// estimator (`offset_free`, or `measure="position"`) also `q_est (K, nv)` (joint
/// coordinates), `v_est (K, nv)` and with `offset_free` `d_est (K, nv)` and the true
/// disturbance `d_true (K, nv)` (N·m), and `armature_est (K, nv)` (kg·m², unless
/// `estimate_armature=False`), the columns of `track.csv`. Ctrl-C stops the run and raises `KeyboardInterrupt`.
#[pyfunction]
#[pyo3(signature = (robot, **scenario))]
fn track<'py>(
    py: Python<'py>,
    robot: &PyRobot,
    scenario: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let kw = Keywords::new(scenario, "track", TRACK_KEYWORDS)?;
    let loaded = &robot.loaded;
    let dof = loaded.model.dof();
    let mut s = Scenario::for_robot(&loaded.model);
    let w_position = kw.raw("w_position")?;
    let w_velocity = kw.raw("w_velocity")?;
    let w_torque = kw.raw("w_torque")?;
    let constraints: String = kw.or("constraints", "urdf".to_owned())?;
    let solver: Option<String> = kw.get("solver")?;
    let terminal: String = kw.or("terminal", "q".to_owned())?;
    let first_stage: Option<String> = kw.get("first_stage")?;
    let measure: Option<String> = kw.get("measure")?;
    let linearize: String = kw.or("linearize", "nominal".to_owned())?;
    let plan_defect: String = kw.or("plan_defect", "exp-euler".to_owned())?;
    let noise = FilterNoise::default();
    let offset_free: bool = kw.or("offset_free", false)?;
    s.tracker = Settings {
        ts: kw.or("ts", s.tracker.ts)?,
        horizon: kw.or("horizon", s.tracker.horizon)?,
        constraints: &constraints,
        solver: solver.as_deref(),
        w_position: w_position.as_ref(),
        w_velocity: w_velocity.as_ref(),
        w_torque: w_torque.as_ref(),
        terminal: &terminal,
        first_stage: first_stage.as_deref(),
        prefetch: kw.or("prefetch", false)?,
        substeps: kw.or("substeps", s.tracker.substeps)?,
        defect: !kw.or("no_defect", false)?,
        limit_margin: kw.or(
            "limit_margin",
            recede::track::default_limit_margin(offset_free),
        )?,
        torque_rate: kw.get("torque_rate")?,
        offset_free,
        estimate_armature: kw.or("estimate_armature", true)?,
        measure: measure.as_deref(),
        linearize: &linearize,
        sqp_tolerance: kw.or("sqp_tolerance", recede::track::SQP_TOLERANCE)?,
        sqp_iterations: kw.or("sqp_iterations", recede::track::SQP_MAX_ITERATIONS)?,
        plan_defect: &plan_defect,
        filter_noise: FilterNoise {
            position: kw.or("kf_position_noise", noise.position)?,
            velocity: kw.or("kf_velocity_noise", noise.velocity)?,
            acceleration: kw.or("kf_acceleration_noise", noise.acceleration)?,
            disturbance_rate: kw.or("kf_disturbance_rate", noise.disturbance_rate)?,
        },
    }
    .config(robot)?;
    s.tracker.open_loop = kw.or("open_loop", false)?;
    if let Some(name) = kw.get::<String>("qp_solver")? {
        (s.tracker.qp_solver, s.tracker.qp_formulation) = choice("qp_solver", &name, QP_SOLVERS)?;
    }
    s.tracker.qp_max_iterations = kw.or("qp_iterations", s.tracker.qp_max_iterations)?;
    s.tracker.qp_time_limit = kw.or("qp_time_limit", s.tracker.qp_time_limit)?;
    let nv = robot.nv();
    let per_joint = |key: &str, max: f64, unit: &str| {
        crate::convert::joint_values(
            &format!("track: {key}"),
            kw.raw(key)?.as_ref(),
            nv,
            max,
            unit,
        )
    };
    let model = &robot.loaded.model;
    // Damping and friction may also come from the URDF's <dynamics>.
    let damping = |key: &str| {
        crate::convert::damping_values(&format!("track: {key}"), kw.raw(key)?.as_ref(), model)
    };
    let friction = |key: &str| {
        crate::convert::friction_values(&format!("track: {key}"), kw.raw(key)?.as_ref(), model)
    };
    s.tracker.model_friction = recede_robot::simulate::joint_frictions(
        &damping("model_damping")?,
        &friction("model_friction")?,
        nv,
    )
    .map_err(|e| error(format!("track: {e}")))?;
    s.duration = kw.or("duration", s.duration)?;
    s.amplitude = kw.or("amplitude", loaded.reference.amplitude)?;
    s.frequency = kw.or("frequency", loaded.reference.frequency)?;
    s.offset = kw.or("offset", s.offset)?;
    s.mismatch = kw.or("mismatch", s.mismatch)?;
    s.payload = kw.or("payload", s.payload)?;
    s.damping = damping("damping")?;
    s.friction = friction("friction")?;
    s.armature = per_joint("armature", MAX_ARMATURE, "a rotor inertia in kg·m²")?;
    s.model_armature = per_joint("model_armature", MAX_ARMATURE, "a rotor inertia in kg·m²")?;
    s.encoder_resolution = kw.or("encoder_resolution", s.encoder_resolution)?;
    s.encoder_noise = kw.or("encoder_noise", s.encoder_noise)?;
    s.tracker.model_delay = kw.or("model_delay", false)?;
    // A delay the model knows is the plant's too, as with `--model-delay`.
    s.delay = kw.or("delay", s.delay)? || s.tracker.model_delay;
    s.disturbance = match (kw.raw("bias")?, kw.raw("disturbance")?) {
        (Some(_), Some(_)) => {
            return Err(error(
                "track: bias and disturbance are one setting (disturbance is the older name of bias): pass one of them",
            ))
        }
        (Some(b), None) | (None, Some(b)) => crate::convert::joint_values_in(
            "track: bias",
            Some(&b),
            nv,
            -MAX_TORQUE,
            MAX_TORQUE,
            "a joint torque in N·m",
        )?,
        (None, None) => s.disturbance,
    };
    s.random_disturbance = kw.or("random_disturbance", s.random_disturbance)?;
    s.noise = kw.or("noise", s.noise)?;
    s.seed = kw.or("seed", s.seed)?;
    s.settle_time = kw.or("settle_time", s.settle_time)?;
    s.step_time = kw.or("step_time", s.step_time)?;
    // `push`: one "JOINT=N·m·s@t" or a list of them, as `recede track --push`.
    if let Some(push) = kw.raw("push")? {
        let items: Vec<String> = match push.extract::<String>() {
            Ok(one) => vec![one],
            Err(_) => push
                .extract()
                .map_err(|_| error("track: push is \"JOINT=N·m·s@t\" or a list of them"))?,
        };
        s.pushes = items
            .iter()
            .map(|p| {
                p.parse::<recede::track::Push>()
                    .map_err(|e| error(format!("track: push: {e}")))
            })
            .collect::<PyResult<_>>()?;
    }
    s.reference_csv = kw.get::<PathBuf>("reference_csv")?;
    let mut own_reference: Option<PyReference> = None;
    if let Some(reference) = kw.raw("reference")? {
        if let Ok(r) = reference.cast::<PyReference>() {
            own_reference = Some(r.get().clone());
        } else {
            let name: String = reference.extract().map_err(|_| {
                error("track: reference is \"sine\", \"minjerk\", \"step\" or a recede.Reference")
            })?;
            s.reference = choice(
                "reference",
                &name,
                &[
                    ("sine", ReferenceKind::Sine),
                    ("minjerk", ReferenceKind::Minjerk),
                    ("step", ReferenceKind::Step),
                ],
            )?;
        }
    }
    let progress = kw.raw("progress")?;
    if let Some(p) = &progress {
        if !p.is_callable() {
            return Err(error("track: progress is a callable progress(k, steps)"));
        }
    }
    s.validate(dof).or_raise()?;
    let native = loaded.entry.as_ref().is_some_and(|e| e.native.is_some());
    let models = if native {
        0
    } else {
        2 + usize::from(s.tracker.prefetch)
    };
    let needed = s
        .memory_estimate(dof)
        .saturating_add(models.saturating_mul(pinocchio_data_bytes(dof)));
    check_memory(
        &format!("the run ({} steps of {dof} joints)", s.steps()),
        needed,
        if models > 0 { dof } else { 0 },
    )
    .or_raise()?;

    let (mut model, plant) = s.model_and_plant(&robot.new_dynamics()?).or_raise()?;
    let nominal = match &own_reference {
        Some(r) => {
            let path = r.path(robot, &model)?;
            sample_reference(
                &loaded.model,
                &mut model,
                path.as_ref(),
                &s,
                "slow the reference down",
            )
            .or_raise()?
        }
        None => reference_nominal(&loaded.model, &mut model, &loaded.home, &s).or_raise()?,
    };
    let steps = s.steps();
    let every = (steps / 100).max(1);
    let mut raised: Option<PyErr> = None;
    let progress = progress.map(Bound::unbind);
    let (log, summary) = py
        .detach(|| {
            run_tracking_until(
                &loaded.model,
                &loaded.name,
                model,
                plant,
                nominal,
                &s,
                |k| {
                    if (k + 1) % every != 0 && k + 1 != steps {
                        return ControlFlow::Continue(());
                    }
                    Python::attach(|py| {
                        let result = py.check_signals().and_then(|()| match &progress {
                            Some(p) => p.call1(py, (k + 1, steps)).map(|_| ()),
                            None => Ok(()),
                        });
                        match result {
                            Ok(()) => ControlFlow::Continue(()),
                            Err(e) => {
                                raised = Some(e);
                                ControlFlow::Break(())
                            }
                        }
                    })
                },
            )
        })
        .or_raise()?;
    if let Some(e) = raised {
        return Err(e);
    }
    let out = PyDict::new(py);
    out.set_item("t", array1_slice(py, &log.t))?;
    out.set_item("q", stack_rows(py, &log.q, dof))?;
    out.set_item("q_ref", stack_rows(py, &log.q_ref, dof))?;
    out.set_item("v", stack_rows(py, &log.v, dof))?;
    out.set_item("u", stack_rows(py, &log.u, dof))?;
    out.set_item("step_us", array1_slice(py, &log.step_us))?;
    // With an estimator, as track.csv has them: θ̂, v̂, d̂ (offset-free) and the true d.
    if !log.estimates.is_empty() && log.estimates.len() == log.t.len() {
        let pick = |f: fn(&Estimate) -> &DVector<f64>| -> Vec<DVector<f64>> {
            log.estimates.iter().map(|e| f(e).clone()).collect()
        };
        out.set_item("q_est", stack_rows(py, &pick(|e| &e.theta), dof))?;
        out.set_item("v_est", stack_rows(py, &pick(|e| &e.v), dof))?;
        if s.tracker.estimator.as_ref().is_some_and(|e| e.offset_free) {
            out.set_item("d_est", stack_rows(py, &pick(|e| &e.disturbance), dof))?;
            if log.disturbance.len() == log.t.len() {
                out.set_item("d_true", stack_rows(py, &log.disturbance, dof))?;
            }
        }
        if recede::track::armature_estimated(&s.tracker) {
            out.set_item("armature_est", stack_rows(py, &pick(|e| &e.armature), dof))?;
        }
    }
    // Stamped as summary.json is: what produced it.
    let summary = to_python(py, &summary)?;
    summary.set_item("recede", to_python(py, &recede::provenance::stamp())?)?;
    out.set_item("summary", summary)?;
    Ok(out)
}

/// `recede linearize` at one point: `q` joint coordinates (default home), `v` and `tau`
/// (default 0). Returns `M`, `C`, `g`, the continuous `Ac`, `Bc`, `c = f(x, u)`, and the ZOH
/// `A`, `B`, `d` over `ts` (with `ẋ* = 0`: `c` is the affine term).
#[pyfunction]
#[pyo3(signature = (robot, q = None, v = None, tau = None, ts = 0.005))]
fn linearize<'py>(
    py: Python<'py>,
    robot: &PyRobot,
    q: Option<&Bound<'py, PyAny>>,
    v: Option<&Bound<'py, PyAny>>,
    tau: Option<&Bound<'py, PyAny>>,
    ts: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let nv = robot.nv();
    let given = |what: &str, x: Option<&Bound<'py, PyAny>>, default: DVector<f64>| match x
        .filter(|x| !x.is_none())
    {
        Some(x) => vector(what, x, Some(nv)),
        None => Ok(default),
    };
    let theta = given("q", q, robot.loaded.home.clone())?;
    let v = given("v", v, DVector::zeros(nv))?;
    let tau = given("tau", tau, DVector::zeros(nv))?;
    if !(ts.is_finite() && ts > 0.0) {
        return Err(error(format!("ts = {ts}: must be finite and > 0")));
    }
    let (m, c, g, lin, discrete) = robot.with_dynamics(|d| {
        let q = d.integrate(&d.neutral(), &theta).or_raise()?;
        let m = d.mass_matrix(&q).or_raise()?;
        let c = d.coriolis(&q, &v).or_raise()?;
        let g = d.gravity(&q).or_raise()?;
        let lin = d.linearize(&q, &v, &tau).or_raise()?;
        let discrete = recede_zoh::discretize_affine(&lin.ac, &lin.bc, &lin.f, ts).or_raise()?;
        Ok((m, c, g, lin, discrete))
    })?;
    let out = PyDict::new(py);
    out.set_item("M", array2(py, &m))?;
    out.set_item("C", array2(py, &c))?;
    out.set_item("g", array1(py, &g))?;
    out.set_item("Ac", array2(py, &lin.ac))?;
    out.set_item("Bc", array2(py, &lin.bc))?;
    out.set_item("c", array1(py, &lin.f))?;
    out.set_item("A", array2(py, &discrete.a))?;
    out.set_item("B", array2(py, &discrete.b))?;
    out.set_item("d", array1(py, &discrete.d))?;
    Ok(out)
}

/// The tracker's stages along `reference` sampled every `ts` (default: the reference's own),
/// in one call: `K = round(duration / ts)` stages, stage `k` from node `k` to `k + 1`, each
/// as `LtvTracker` builds it (bit for bit): `A (K, nx, nx)`, `B (K, nx, nu)`, the discrete
/// defect `d (K, nx)` (by `substeps` RK4 steps per period), `tau_star (K, nu)` (RNEA at the
/// nodes), and the nodes `t (K,)`, `q (K, nq)`, `v (K, nv)`, `a (K, nv)`.
#[pyfunction]
#[pyo3(signature = (robot, reference, ts = None, substeps = 4))]
fn linearize_trajectory<'py>(
    py: Python<'py>,
    robot: &PyRobot,
    reference: &PyReference,
    ts: Option<f64>,
    substeps: i64,
) -> PyResult<Bound<'py, PyDict>> {
    let substeps = crate::convert::count("substeps", substeps)?;
    let ts = ts.unwrap_or(reference.ts);
    if !(ts.is_finite() && ts > 0.0) {
        return Err(error(format!("ts = {ts}: must be finite and > 0")));
    }
    let stages = reference.steps(ts);
    if stages == 0 {
        return Err(error(format!(
            "the reference lasts {} s, shorter than one period ts = {ts} s",
            reference.duration
        )));
    }
    let mut model = robot.new_dynamics()?;
    let (nx, nu) = (2 * robot.nv(), robot.nv());
    // A, B, d, τ* of every stage, and their copies in the returned arrays.
    let per_stage = 2 * 8 * (nx * nx + nx * nu + nx + nu) + 2 * std::mem::size_of::<DVector<f64>>();
    let nominal = reference.nominal(robot, &model, ts, stages + 1, per_stage)?;
    let lin = py
        .detach(|| recede_track::linearize_trajectory(&mut model, &nominal, substeps, true))
        .or_raise()?;
    let (nv, nq) = (robot.nv(), robot.nq());
    let out = PyDict::new(py);
    out.set_item("A", stack_matrices(py, &lin.a, (2 * nv, 2 * nv)))?;
    out.set_item("B", stack_matrices(py, &lin.b, (2 * nv, nv)))?;
    out.set_item("d", stack_rows(py, &lin.d, 2 * nv))?;
    out.set_item("tau_star", stack_rows(py, &lin.tau_star, nv))?;
    let t: Vec<f64> = (0..stages).map(|k| k as f64 * ts).collect();
    out.set_item("t", array1_slice(py, &t))?;
    out.set_item("q", stack_rows(py, &nominal.q[..stages], nq))?;
    out.set_item("v", stack_rows(py, &nominal.v[..stages], nv))?;
    out.set_item("a", stack_rows(py, &nominal.a[..stages], nv))?;
    Ok(out)
}

const LESSON_KEYWORDS: &[&str] = &[
    "ts", "inertia", "horizon", "q", "r", "terminal", "x0", "duration", "target",
];

/// The lesson's 1-DOF example, as `recede lesson --json` prints it: keywords `ts`,
/// `inertia`, `horizon`, `q` (the two diagonal weights), `r`, `terminal` (`"q"` or
/// `"dare"`), `x0` (two numbers), `duration`, `target`.
#[pyfunction]
#[pyo3(signature = (**settings))]
fn lesson<'py>(
    py: Python<'py>,
    settings: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let kw = Keywords::new(settings, "lesson", LESSON_KEYWORDS)?;
    let mut s = LessonSettings::default();
    let pair = |key: &str, default: [f64; 2]| -> PyResult<[f64; 2]> {
        match kw.raw(key)? {
            None => Ok(default),
            Some(value) => {
                let v = vector(key, &value, Some(2))?;
                Ok([v[0], v[1]])
            }
        }
    };
    s.ts = kw.or("ts", s.ts)?;
    s.inertia = kw.or("inertia", s.inertia)?;
    s.horizon = kw.or("horizon", s.horizon)?;
    s.q = pair("q", s.q)?;
    s.r = kw.or("r", s.r)?;
    if let Some(t) = kw.get::<String>("terminal")? {
        s.terminal = choice(
            "terminal",
            &t,
            &[("q", LessonTerminal::Q), ("dare", LessonTerminal::Dare)],
        )?;
    }
    s.x0 = pair("x0", s.x0)?;
    s.duration = kw.or("duration", s.duration)?;
    s.target = kw.or("target", s.target)?;
    let report = py.detach(|| recede::lesson::run(&s)).or_raise()?;
    to_python(py, &report)
}
