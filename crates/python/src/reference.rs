//! `recede.Reference`: joint references from samples, or the sine / minimum-jerk of
//! `recede track`.
use crate::convert::{array1_slice, error, rows, stack_rows, OrRaise};
use crate::robot::PyRobot;
use nalgebra::DVector;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use recede::setup::check_memory;
use recede_robot::trajectory::sinusoid_within_limits;
use recede_robot::{Dynamics, JointPath, MinimumJerk, NominalTrajectory, SampledPath, Sinusoid};

/// Position margin of the sine's amplitude to the joint limits, as `recede track`.
const LIMIT_MARGIN: f64 = 0.02;

#[derive(Debug, Clone)]
pub(crate) enum Source {
    /// Rows of joint coordinates (`nv` wide) or configurations (`nq`), every `ts`.
    Samples {
        q: Vec<DVector<f64>>,
        v: Option<Vec<DVector<f64>>>,
        a: Option<Vec<DVector<f64>>>,
    },
    Sine(Sinusoid),
    Minjerk(MinimumJerk),
}

/// A joint reference: samples every `ts` seconds, or the sine / minimum-jerk of
/// `recede track`.
///
/// From samples, `q` is `(K, nv)` joint coordinates (or `(K, nq)` configurations); between
/// and beyond the samples the path is the natural cubic spline through them (zero second
/// derivative at both ends), whose derivatives give `v` and `a` where they are not given;
/// past the last sample it holds that sample at rest. A tracker on a reference of duration
/// `T` runs `round(T / ts)` steps; its horizon reaches `N` steps past `T`.
#[pyclass(module = "recede._recede", name = "Reference", frozen)]
#[derive(Debug, Clone)]
pub struct PyReference {
    pub(crate) source: Source,
    /// The robot a sine or minimum-jerk reference was made for (its home and limits).
    pub(crate) robot: Option<String>,
    pub(crate) ts: f64,
    pub(crate) duration: f64,
}

fn positive(what: &str, value: f64) -> PyResult<f64> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(error(format!("{what} = {value}: must be finite and > 0")))
    }
}

impl PyReference {
    /// The path in joint coordinates for `robot`, configurations converted with `dynamics`
    /// (the robot's).
    pub(crate) fn path(
        &self,
        robot: &PyRobot,
        dynamics: &dyn Dynamics,
    ) -> PyResult<Box<dyn JointPath + Send + Sync>> {
        if let Some(made_for) = self.robot.as_deref() {
            if made_for != robot.loaded.name {
                return Err(error(format!(
                    "this {} reference was made for {made_for} (around its home, within its \
                     limits), not {}: make it with Reference.{}({})",
                    self.kind_name(),
                    robot.loaded.name,
                    self.kind_name(),
                    robot.loaded.name
                )));
            }
        }
        let nv = robot.nv();
        let check_dof = |dof: usize| -> PyResult<()> {
            if dof == nv {
                Ok(())
            } else {
                Err(error(format!(
                    "the reference has {dof} joints, the robot {} has {nv}",
                    robot.loaded.name
                )))
            }
        };
        match &self.source {
            Source::Sine(s) => {
                check_dof(s.dof())?;
                Ok(Box::new(s.clone()))
            }
            Source::Minjerk(m) => {
                check_dof(m.dof())?;
                Ok(Box::new(m.clone()))
            }
            Source::Samples { q, v, a } => {
                let width = q.first().map_or(0, |r| r.len());
                let nq = robot.nq();
                let theta = if width == nv {
                    q.clone()
                } else if width == nq {
                    let neutral = dynamics.neutral();
                    q.iter()
                        .map(|qk| dynamics.difference(&neutral, qk).or_raise())
                        .collect::<PyResult<_>>()?
                } else {
                    return Err(error(format!(
                        "the reference's q has {width} columns; the robot {} takes {nv} joint \
                         coordinates{}",
                        robot.loaded.name,
                        if nq != nv {
                            format!(" or {nq} configuration entries")
                        } else {
                            String::new()
                        }
                    )));
                };
                for (what, rows) in [("v", v), ("a", a)] {
                    if let Some(rows) = rows {
                        let w = rows.first().map_or(0, |r| r.len());
                        if w != nv {
                            return Err(error(format!(
                                "the reference's {what} has {w} columns, expected {nv} (one per joint)"
                            )));
                        }
                    }
                }
                let t: Vec<f64> = (0..theta.len()).map(|k| k as f64 * self.ts).collect();
                Ok(Box::new(
                    SampledPath::new(&t, theta, v.clone(), a.clone()).or_raise()?,
                ))
            }
        }
    }

    /// The nominal at `t_k = k ts`, `k < nodes`; refused before it is allocated when
    /// `nodes` nodes of `extra_per_node` more bytes each (what the caller keeps per node)
    /// would not fit in memory.
    pub(crate) fn nominal(
        &self,
        robot: &PyRobot,
        dynamics: &dyn Dynamics,
        ts: f64,
        nodes: usize,
        extra_per_node: usize,
    ) -> PyResult<NominalTrajectory> {
        let (nq, nv) = (robot.nq(), robot.nv());
        let per_node = [nv, nq, nv, nv]
            .iter()
            .map(|n| std::mem::size_of::<DVector<f64>>() + 8 * n)
            .sum::<usize>()
            .saturating_add(extra_per_node);
        check_memory(
            &format!("{nodes} reference nodes of {nv} joints"),
            nodes.saturating_mul(per_node),
            0,
        )
        .map_err(|e| error(format!("{e}: shorten the reference or raise ts")))?;
        let path = self.path(robot, dynamics)?;
        NominalTrajectory::sample(dynamics, path.as_ref(), ts, nodes).or_raise()
    }

    fn kind_name(&self) -> &'static str {
        match self.source {
            Source::Samples { .. } => "samples",
            Source::Sine(_) => "sine",
            Source::Minjerk(_) => "minjerk",
        }
    }

    /// Steps a tracker at `ts` runs on this reference.
    pub(crate) fn steps(&self, ts: f64) -> usize {
        (self.duration / ts).round() as usize
    }

    fn analytic(
        robot: &PyRobot,
        amplitude: Option<f64>,
        frequency: Option<f64>,
        duration: f64,
        ts: f64,
    ) -> PyResult<(Sinusoid, f64)> {
        let amplitude = amplitude.unwrap_or(robot.loaded.reference.amplitude);
        let frequency = frequency.unwrap_or(robot.loaded.reference.frequency);
        for (what, v) in [("amplitude", amplitude), ("frequency", frequency)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(error(format!("{what} = {v}: must be finite and >= 0")));
            }
        }
        positive("duration", duration)?;
        positive("ts", ts)?;
        if frequency > 0.5 / ts {
            return Err(error(format!(
                "frequency = {frequency} Hz is above the Nyquist frequency 1/(2 ts) = {} Hz",
                0.5 / ts
            )));
        }
        let sine = sinusoid_within_limits(
            &robot.loaded.model,
            &robot.loaded.home,
            amplitude,
            frequency,
            LIMIT_MARGIN,
        )
        .or_raise()?;
        Ok((sine, frequency))
    }
}

#[pymethods]
impl PyReference {
    #[new]
    #[pyo3(signature = (q, v = None, a = None, *, ts))]
    fn py_new(
        q: &Bound<'_, PyAny>,
        v: Option<&Bound<'_, PyAny>>,
        a: Option<&Bound<'_, PyAny>>,
        ts: f64,
    ) -> PyResult<Self> {
        positive("ts", ts)?;
        let q = rows("q", q)?;
        if q.len() < 2 {
            return Err(error(format!(
                "q has {} sample(s): a reference needs at least 2 rows (one per period ts)",
                q.len()
            )));
        }
        let optional = |what: &str, x: Option<&Bound<'_, PyAny>>| -> PyResult<_> {
            match x.filter(|x| !x.is_none()) {
                None => Ok(None),
                Some(x) => {
                    let r = rows(what, x)?;
                    if r.len() != q.len() {
                        return Err(error(format!(
                            "{what} has {} rows and q {}: give one row per sample",
                            r.len(),
                            q.len()
                        )));
                    }
                    Ok(Some(r))
                }
            }
        };
        let (v, a) = (optional("v", v)?, optional("a", a)?);
        let duration = (q.len() - 1) as f64 * ts;
        Ok(Self {
            source: Source::Samples { q, v, a },
            robot: None,
            ts,
            duration,
        })
    }

    /// `θ_i(t) = home_i + a_i sin(2π f t)`, `a_i` clipped to each joint's range (2 % margin).
    /// `None`: the robot's defaults (`Robot.default_amplitude`, `default_frequency`).
    #[staticmethod]
    #[pyo3(signature = (robot, amplitude = None, frequency = None, duration = 3.0, ts = 0.005))]
    fn sine(
        robot: &PyRobot,
        amplitude: Option<f64>,
        frequency: Option<f64>,
        duration: f64,
        ts: f64,
    ) -> PyResult<Self> {
        let (sine, _) = Self::analytic(robot, amplitude, frequency, duration, ts)?;
        Ok(Self {
            source: Source::Sine(sine),
            robot: Some(robot.loaded.name.clone()),
            ts,
            duration,
        })
    }

    /// Minimum-jerk moves home → home + a → home − a → home, each `1 / (2f)` long, `a` the
    /// sine's clipped amplitude.
    #[staticmethod]
    #[pyo3(signature = (robot, amplitude = None, frequency = None, duration = 3.0, ts = 0.005))]
    fn minjerk(
        robot: &PyRobot,
        amplitude: Option<f64>,
        frequency: Option<f64>,
        duration: f64,
        ts: f64,
    ) -> PyResult<Self> {
        let (sine, frequency) = Self::analytic(robot, amplitude, frequency, duration, ts)?;
        let path = recede::track::minimum_jerk(&robot.loaded.home, &sine.amplitude, frequency);
        Ok(Self {
            source: Source::Minjerk(path),
            robot: Some(robot.loaded.name.clone()),
            ts,
            duration,
        })
    }

    /// Sampling period of the samples, or the default of `sample` (s).
    #[getter]
    fn ts(&self) -> f64 {
        self.ts
    }

    /// Length of the reference (s): `(K − 1) ts` from samples.
    #[getter]
    fn duration(&self) -> f64 {
        self.duration
    }

    /// `"samples"`, `"sine"` or `"minjerk"`.
    #[getter]
    fn kind(&self) -> &'static str {
        self.kind_name()
    }

    /// The reference at `t_k = k ts`, `k < nodes` (default `round(duration / ts) + 1`):
    /// `t (K,)`, `theta (K, nv)`, `q (K, nq)`, `v (K, nv)`, `a (K, nv)`.
    #[pyo3(signature = (robot, ts = None, nodes = None))]
    fn sample<'py>(
        &self,
        py: Python<'py>,
        robot: &PyRobot,
        ts: Option<f64>,
        nodes: Option<i64>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let ts = positive("ts", ts.unwrap_or(self.ts))?;
        let nodes = match nodes {
            None => self.steps(ts) + 1,
            Some(n) => crate::convert::count("nodes", n)?,
        };
        let nominal = robot.with_dynamics(|d| self.nominal(robot, d, ts, nodes, 0))?;
        let out = PyDict::new(py);
        let t: Vec<f64> = (0..nominal.len()).map(|k| k as f64 * ts).collect();
        let nv = robot.nv();
        out.set_item("t", array1_slice(py, &t))?;
        out.set_item("theta", stack_rows(py, &nominal.theta, nv))?;
        out.set_item("q", stack_rows(py, &nominal.q, robot.nq()))?;
        out.set_item("v", stack_rows(py, &nominal.v, nv))?;
        out.set_item("a", stack_rows(py, &nominal.a, nv))?;
        Ok(out)
    }

    fn __repr__(&self) -> String {
        format!(
            "Reference({}, duration = {} s, ts = {} s)",
            self.kind(),
            self.duration,
            self.ts
        )
    }
}
