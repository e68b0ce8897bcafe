//! Nominal joint trajectories `(q*, v*, a*)` sampled at `Ts`, and reference generators that
//! stay inside a model's limits.
//!
//! Paths are written in joint coordinates `θ ∈ R^nv` (an angle per revolute or continuous
//! joint, a distance per prismatic joint) and mapped to configurations by
//! `q = integrate(neutral, θ)`, which for continuous joints gives `(cos θ, sin θ)`.
//!
//! | path | `θ(t)` |
//! |---|---|
//! | [`Sinusoid`] | `θ_i(t) = c_i + a_i sin(2π f_i t)` |
//! | [`MinimumJerk`] | `θ(t) = w_j + (w_{j+1} − w_j)(10s³ − 15s⁴ + 6s⁵)`, `s = (t − jT)/T` |
use crate::dynamics::Dynamics;
use crate::error::DynamicsError;
use crate::model::RobotModel;
use nalgebra::DVector;
use std::f64::consts::PI;

/// Most nodes of a nominal trajectory: 23 h at 5 ms, beyond any run (the CLI stops at
/// 10 million steps).
pub const MAX_NODES: usize = 1 << 24;

/// A path in joint coordinates with its first two derivatives.
pub trait JointPath {
    /// Number of joint coordinates.
    fn dof(&self) -> usize;
    /// `(θ(t), θ̇(t), θ̈(t))`.
    fn evaluate(&self, t: f64) -> (DVector<f64>, DVector<f64>, DVector<f64>);
    /// Checks the path's own data (sizes agree, numbers finite): a path with public fields
    /// can hold anything. [`NominalTrajectory::sample`] calls it first.
    fn check(&self) -> Result<(), DynamicsError> {
        Ok(())
    }
}

/// `column` has `len` entries (`len_what` names the count), each of `width` finite numbers.
fn check_column(
    len_what: &'static str,
    what: &'static str,
    column: &[DVector<f64>],
    len: usize,
    width: usize,
) -> Result<(), DynamicsError> {
    if column.len() != len {
        return Err(DynamicsError::DimensionMismatch {
            what: len_what,
            expected: len,
            got: column.len(),
        });
    }
    for x in column {
        if x.len() != width {
            return Err(DynamicsError::DimensionMismatch {
                what,
                expected: width,
                got: x.len(),
            });
        }
        check_finite(what, x)?;
    }
    Ok(())
}

/// The first non-finite entry of `x`, as [`DynamicsError::NonFinite`].
fn check_finite(what: &'static str, x: &DVector<f64>) -> Result<(), DynamicsError> {
    match x.iter().position(|e| !e.is_finite()) {
        Some(index) => Err(DynamicsError::NonFinite { what, index }),
        None => Ok(()),
    }
}

/// `θ_i(t) = c_i + a_i sin(2π f_i t)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Sinusoid {
    pub center: DVector<f64>,
    pub amplitude: DVector<f64>,
    /// Frequency per joint (Hz).
    pub frequency: DVector<f64>,
}

impl JointPath for Sinusoid {
    fn dof(&self) -> usize {
        self.center.len()
    }
    /// A joint missing from `amplitude` or `frequency` (see [`JointPath::check`]) holds
    /// its center.
    fn evaluate(&self, t: f64) -> (DVector<f64>, DVector<f64>, DVector<f64>) {
        let n = self.center.len();
        let mut p = self.center.clone();
        let mut v = DVector::zeros(n);
        let mut a = DVector::zeros(n);
        for i in 0..n {
            let amplitude = self.amplitude.get(i).copied().unwrap_or(0.0);
            let w = 2.0 * PI * self.frequency.get(i).copied().unwrap_or(0.0);
            let (s, c) = (w * t).sin_cos();
            p[i] += amplitude * s;
            v[i] = amplitude * w * c;
            a[i] = -amplitude * w * w * s;
        }
        (p, v, a)
    }
    fn check(&self) -> Result<(), DynamicsError> {
        let n = self.center.len();
        for (what, x) in [
            ("sinusoid center", &self.center),
            ("sinusoid amplitude", &self.amplitude),
            ("sinusoid frequency", &self.frequency),
        ] {
            if x.len() != n {
                return Err(DynamicsError::DimensionMismatch {
                    what,
                    expected: n,
                    got: x.len(),
                });
            }
            check_finite(what, x)?;
        }
        Ok(())
    }
}

/// A path through samples `(t_i, θ_i)`, `t_i` strictly increasing (shifted so that
/// `t_0 = 0`): `θ(t)` is the natural cubic spline through them (C², second derivative zero at
/// both ends), `θ̇` and `θ̈` its derivatives — or, where the samples carry velocities
/// (accelerations), those interpolated linearly. Before the first sample and after the last
/// the path holds the end sample with zero velocity and acceleration; at the end samples
/// themselves it has their own velocity and acceleration.
#[derive(Debug, Clone, PartialEq)]
pub struct SampledPath {
    t: Vec<f64>,
    theta: Vec<DVector<f64>>,
    /// Second derivatives of the spline at the samples.
    curvature: Vec<DVector<f64>>,
    v: Option<Vec<DVector<f64>>>,
    a: Option<Vec<DVector<f64>>>,
}

impl SampledPath {
    /// The path through `theta` at times `t` (at least two samples), with optional sampled
    /// velocities `v` and accelerations `a` (one per sample).
    pub fn new(
        t: &[f64],
        theta: Vec<DVector<f64>>,
        v: Option<Vec<DVector<f64>>>,
        a: Option<Vec<DVector<f64>>>,
    ) -> Result<Self, DynamicsError> {
        let n = t.len();
        if n < 2 {
            return Err(DynamicsError::DimensionMismatch {
                what: "reference samples (at least 2)",
                expected: 2,
                got: n,
            });
        }
        let dof = theta.first().map_or(0, |x| x.len());
        for (what, column) in [
            ("theta", Some(&theta)),
            ("v", v.as_ref()),
            ("a", a.as_ref()),
        ] {
            let Some(column) = column else { continue };
            check_column(what, what, column, n, dof)?;
        }
        for (i, pair) in t.windows(2).enumerate() {
            if !(pair[0].is_finite() && pair[1].is_finite() && pair[1] > pair[0]) {
                return Err(DynamicsError::InvalidParameter {
                    what: "sample time",
                    value: pair[1],
                    requirement: if i == 0 && !pair[0].is_finite() {
                        "finite"
                    } else {
                        "finite and strictly increasing"
                    },
                });
            }
        }
        let t: Vec<f64> = t.iter().map(|x| x - t[0]).collect();
        // Shifting can overflow (t from -1e308 to 1e308) or merge times that differ by less
        // than their rounding.
        if let Some(pair) = t.windows(2).find(|w| !(w[1].is_finite() && w[1] > w[0])) {
            return Err(DynamicsError::OutOfRange {
                what: "sample time after shifting the first to 0",
                value: pair[1],
                requirement: "finite and strictly increasing: the times are too far apart \
                              or too close together for f64",
            });
        }
        // Natural spline: h_{i−1} m_{i−1} + 2 (h_{i−1} + h_i) m_i + h_i m_{i+1}
        //   = 6 ((θ_{i+1} − θ_i)/h_i − (θ_i − θ_{i−1})/h_{i−1}),  m_0 = m_{n−1} = 0,
        // by the Thomas algorithm (diagonally dominant: no pivoting needed).
        let h: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
        let mut curvature = vec![DVector::zeros(dof); n];
        if n > 2 {
            let mut diag = vec![0.0; n];
            let mut rhs = vec![DVector::zeros(dof); n];
            for i in 1..n - 1 {
                diag[i] = 2.0 * (h[i - 1] + h[i]);
                rhs[i] = ((&theta[i + 1] - &theta[i]) / h[i]
                    - (&theta[i] - &theta[i - 1]) / h[i - 1])
                    * 6.0;
            }
            for i in 2..n - 1 {
                let w = h[i - 1] / diag[i - 1];
                diag[i] -= w * h[i - 1];
                let previous = rhs[i - 1].clone();
                rhs[i] -= previous * w;
            }
            for i in (1..n - 1).rev() {
                let next = if i + 1 < n - 1 {
                    &curvature[i + 1] * h[i]
                } else {
                    DVector::zeros(dof)
                };
                curvature[i] = (&rhs[i] - next) / diag[i];
            }
        }
        // Steps of 1e-300 or jumps of 1e300 overflow the second differences.
        for m in &curvature {
            check_finite(
                "reference curvature (samples too close in time for their jumps)",
                m,
            )?;
        }
        Ok(Self {
            t,
            theta,
            curvature,
            v,
            a,
        })
    }

    /// The time of the last sample (the first is 0).
    pub fn duration(&self) -> f64 {
        self.t.last().copied().unwrap_or(0.0)
    }
}

impl JointPath for SampledPath {
    fn dof(&self) -> usize {
        self.theta.first().map_or(0, |x| x.len())
    }
    fn evaluate(&self, t: f64) -> (DVector<f64>, DVector<f64>, DVector<f64>) {
        let n = self.t.len();
        let dof = self.dof();
        // NaN holds the first sample too. At the first and last sample themselves the path
        // is the sample, with its own (given or spline) velocity and acceleration.
        if t.is_nan() || t < 0.0 {
            return (
                self.theta[0].clone(),
                DVector::zeros(dof),
                DVector::zeros(dof),
            );
        }
        if t > self.t[n - 1] {
            return (
                self.theta[n - 1].clone(),
                DVector::zeros(dof),
                DVector::zeros(dof),
            );
        }
        // t_i ≤ t < t_{i+1}, or t = t_{n−1} at the end of the last segment.
        let i = (self.t.partition_point(|x| *x <= t) - 1).min(n - 2);
        let h = self.t[i + 1] - self.t[i];
        let b = (t - self.t[i]) / h;
        let a_w = 1.0 - b;
        let (m0, m1) = (&self.curvature[i], &self.curvature[i + 1]);
        let (p0, p1) = (&self.theta[i], &self.theta[i + 1]);
        let p = p0 * a_w
            + p1 * b
            + (m0 * (a_w * a_w * a_w - a_w) + m1 * (b * b * b - b)) * (h * h / 6.0);
        let linear = |x: &[DVector<f64>]| &x[i] * a_w + &x[i + 1] * b;
        let v = match &self.v {
            Some(v) => linear(v),
            None => {
                (p1 - p0) / h - m0 * ((3.0 * a_w * a_w - 1.0) * h / 6.0)
                    + m1 * ((3.0 * b * b - 1.0) * h / 6.0)
            }
        };
        let acc = match &self.a {
            Some(a) => linear(a),
            None => m0 * a_w + m1 * b,
        };
        (p, v, acc)
    }
}

/// Minimum-jerk moves through `waypoints`, each segment taking `segment_duration`; the path
/// rests at the last waypoint afterwards.
#[derive(Debug, Clone, PartialEq)]
pub struct MinimumJerk {
    pub waypoints: Vec<DVector<f64>>,
    pub segment_duration: f64,
}

impl JointPath for MinimumJerk {
    fn dof(&self) -> usize {
        self.waypoints.first().map_or(0, |w| w.len())
    }
    fn evaluate(&self, t: f64) -> (DVector<f64>, DVector<f64>, DVector<f64>) {
        let n = self.dof();
        let segments = self.waypoints.len().saturating_sub(1);
        let big_t = self.segment_duration;
        if !(big_t.is_finite() && big_t > 0.0) {
            // No finite segment: rest at the first waypoint.
            let first = self
                .waypoints
                .first()
                .cloned()
                .unwrap_or_else(|| DVector::zeros(n));
            return (first, DVector::zeros(n), DVector::zeros(n));
        }
        if segments == 0 || t >= segments as f64 * big_t {
            let last = self
                .waypoints
                .last()
                .cloned()
                .unwrap_or_else(|| DVector::zeros(n));
            return (last, DVector::zeros(n), DVector::zeros(n));
        }
        let t = t.max(0.0);
        let j = ((t / big_t).floor() as usize).min(segments - 1);
        if self.waypoints[j].len() != n || self.waypoints[j + 1].len() != n {
            // Waypoints of different sizes (see `check`): no path between them.
            return (DVector::zeros(n), DVector::zeros(n), DVector::zeros(n));
        }
        let s = (t - j as f64 * big_t) / big_t;
        let (s2, s3) = (s * s, s * s * s);
        let shape = 10.0 * s3 - 15.0 * s3 * s + 6.0 * s3 * s2;
        let dshape = (30.0 * s2 - 60.0 * s3 + 30.0 * s2 * s2) / big_t;
        let ddshape = (60.0 * s - 180.0 * s2 + 120.0 * s3) / (big_t * big_t);
        let delta = &self.waypoints[j + 1] - &self.waypoints[j];
        (
            &self.waypoints[j] + &delta * shape,
            &delta * dshape,
            &delta * ddshape,
        )
    }
    fn check(&self) -> Result<(), DynamicsError> {
        let n = self.dof();
        for w in &self.waypoints {
            if w.len() != n {
                return Err(DynamicsError::DimensionMismatch {
                    what: "waypoint",
                    expected: n,
                    got: w.len(),
                });
            }
            check_finite("waypoint", w)?;
        }
        // +inf is a move that never starts: the path rests at the first waypoint.
        let big_t = self.segment_duration;
        if self.waypoints.len() > 1 && (big_t.is_nan() || big_t <= 0.0) {
            return Err(DynamicsError::OutOfRange {
                what: "segment duration",
                value: big_t,
                requirement: "> 0 (s; infinity to rest at the first waypoint)",
            });
        }
        Ok(())
    }
}

/// A nominal trajectory sampled at `ts`: nodes `k = 0..len`, `t_k = k ts`.
#[derive(Debug, Clone, PartialEq)]
pub struct NominalTrajectory {
    pub ts: f64,
    /// Joint coordinates `θ*_k` (`nv` each).
    pub theta: Vec<DVector<f64>>,
    /// Configurations `q*_k = integrate(neutral, θ*_k)` (`nq` each).
    pub q: Vec<DVector<f64>>,
    /// Velocities `v*_k`.
    pub v: Vec<DVector<f64>>,
    /// Accelerations `a*_k`.
    pub a: Vec<DVector<f64>>,
}

impl NominalTrajectory {
    /// Sample `path` at `t_k = k ts`, `k = 0..nodes` (at most [`MAX_NODES`]); every sample
    /// must be finite.
    pub fn sample(
        dynamics: &dyn Dynamics,
        path: &dyn JointPath,
        ts: f64,
        nodes: usize,
    ) -> Result<Self, DynamicsError> {
        if !(ts.is_finite() && ts > 0.0) {
            return Err(DynamicsError::InvalidParameter {
                what: "ts",
                value: ts,
                requirement: "finite and > 0 (s)",
            });
        }
        if path.dof() != dynamics.nv() {
            return Err(DynamicsError::DimensionMismatch {
                what: "path",
                expected: dynamics.nv(),
                got: path.dof(),
            });
        }
        if nodes > MAX_NODES {
            return Err(DynamicsError::TooLarge {
                what: "nominal nodes",
                value: nodes,
                max: MAX_NODES,
                fix: "sample a shorter duration or a longer ts",
            });
        }
        path.check()?;
        let neutral = dynamics.neutral();
        let mut out = Self {
            ts,
            theta: Vec::new(),
            q: Vec::new(),
            v: Vec::new(),
            a: Vec::new(),
        };
        for column in [&mut out.theta, &mut out.q, &mut out.v, &mut out.a] {
            column
                .try_reserve_exact(nodes)
                .map_err(|_| DynamicsError::NoMemory {
                    what: "nominal nodes",
                    count: nodes,
                    fix: "sample a shorter duration or a longer ts",
                })?;
        }
        let nv = dynamics.nv();
        for k in 0..nodes {
            let (p, v, a) = path.evaluate(k as f64 * ts);
            for (what, x) in [
                ("path position", &p),
                ("path velocity", &v),
                ("path acceleration", &a),
            ] {
                if x.len() != nv {
                    return Err(DynamicsError::DimensionMismatch {
                        what,
                        expected: nv,
                        got: x.len(),
                    });
                }
                // E.g. a frequency so high that (2πf)² overflows, or t_k = k ts overflowing.
                check_finite(what, x)?;
            }
            out.q.push(dynamics.integrate(&neutral, &p)?);
            out.theta.push(p);
            out.v.push(v);
            out.a.push(a);
        }
        Ok(out)
    }

    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.q.len()
    }

    /// Checks what the public fields can break: `ts` finite and > 0, one `θ`, `q`, `v`, `a`
    /// per node, of `nv`, `nq`, `nv`, `nv` finite entries for `dynamics`.
    pub fn check(&self, dynamics: &dyn Dynamics) -> Result<(), DynamicsError> {
        if !(self.ts.is_finite() && self.ts > 0.0) {
            return Err(DynamicsError::OutOfRange {
                what: "nominal ts",
                value: self.ts,
                requirement: "finite and > 0 (s)",
            });
        }
        let (nq, nv) = (dynamics.nq(), dynamics.nv());
        for (what, nodes, column, n) in [
            (
                "nominal theta",
                "nominal theta nodes (one per q)",
                &self.theta,
                nv,
            ),
            ("nominal q", "nominal q nodes", &self.q, nq),
            ("nominal v", "nominal v nodes (one per q)", &self.v, nv),
            ("nominal a", "nominal a nodes (one per q)", &self.a, nv),
        ] {
            check_column(nodes, what, column, self.len(), n)?;
        }
        Ok(())
    }

    /// Whether nodes `k` and `k + 1` exist in every column (the data of stage `k`).
    pub(crate) fn has_stage(&self, k: usize) -> bool {
        k.checked_add(1).is_some_and(|next| {
            [self.theta.len(), self.q.len(), self.v.len(), self.a.len()]
                .iter()
                .all(|&len| next < len)
        })
    }

    /// The torque along the nominal, `τ*_k = RNEA(q*_k, v*_k, a*_k)` at every node (one
    /// batched call), after [`Self::check`].
    pub fn inverse_dynamics(
        &self,
        dynamics: &mut dyn Dynamics,
    ) -> Result<Vec<DVector<f64>>, DynamicsError> {
        self.check(&*dynamics)?;
        let points: Vec<_> = (0..self.len())
            .map(|k| (self.q[k].clone(), self.v[k].clone(), self.a[k].clone()))
            .collect();
        dynamics.rnea_batch(&points)
    }

    /// True when there is no node.
    pub fn is_empty(&self) -> bool {
        self.q.is_empty()
    }

    /// Nodes `range` alone (its first node becomes node 0), e.g. the part of a reference
    /// that replaces a tracker's from some node on. Errors if `range` is reversed or runs
    /// past a column's end.
    pub fn slice(&self, range: std::ops::Range<usize>) -> Result<Self, DynamicsError> {
        let part = |column: &[DVector<f64>]| {
            column
                .get(range.clone())
                .map(<[DVector<f64>]>::to_vec)
                .ok_or(DynamicsError::DimensionMismatch {
                    what: "slice of the nominal (range start <= end <= nodes)",
                    expected: column.len(),
                    got: range.end.max(range.start),
                })
        };
        Ok(Self {
            ts: self.ts,
            theta: part(&self.theta)?,
            q: part(&self.q)?,
            v: part(&self.v)?,
            a: part(&self.a)?,
        })
    }
}

/// `τ*` from a backend: one per node, `nv` each (a backend is code of the caller's too).
pub(crate) fn check_torques(
    tau: &[DVector<f64>],
    nodes: usize,
    nv: usize,
) -> Result<(), DynamicsError> {
    if tau.len() != nodes {
        return Err(DynamicsError::DimensionMismatch {
            what: "inverse dynamics results (one per node)",
            expected: nodes,
            got: tau.len(),
        });
    }
    match tau.iter().find(|t| t.len() != nv) {
        Some(t) => Err(DynamicsError::DimensionMismatch {
            what: "inverse dynamics result",
            expected: nv,
            got: t.len(),
        }),
        None => Ok(()),
    }
}

/// Which limit a reference exceeds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LimitKind {
    Position,
    Velocity,
    Effort,
}

impl std::fmt::Display for LimitKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            LimitKind::Position => "position",
            LimitKind::Velocity => "velocity",
            LimitKind::Effort => "effort",
        })
    }
}

/// A reference that leaves a limit, at its worst node.
#[derive(Debug, Clone, PartialEq)]
pub struct LimitExcess {
    pub joint: String,
    pub kind: LimitKind,
    pub value: f64,
    pub limit: f64,
    pub time: f64,
}

impl std::fmt::Display for LimitExcess {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "joint {} reaches {} {:.4} at t = {:.3} s, beyond its limit {:.4}",
            self.joint, self.kind, self.value, self.time, self.limit
        )
    }
}

/// A sinusoid around `home` of amplitude `amplitude` and frequency `frequency` on every joint,
/// with each joint's amplitude clipped so that `θ` stays `margin` inside its position limits.
/// Joints whose range leaves no room get zero amplitude.
pub fn sinusoid_within_limits(
    model: &RobotModel,
    home: &DVector<f64>,
    amplitude: f64,
    frequency: f64,
    margin: f64,
) -> Result<Sinusoid, DynamicsError> {
    let n = model.dof();
    if home.len() != n {
        return Err(DynamicsError::DimensionMismatch {
            what: "home",
            expected: n,
            got: home.len(),
        });
    }
    for (what, value) in [
        ("amplitude", amplitude),
        ("frequency", frequency),
        ("margin", margin),
    ] {
        if !(value.is_finite() && value >= 0.0) {
            return Err(DynamicsError::InvalidParameter {
                what,
                value,
                requirement: "finite and >= 0",
            });
        }
    }
    let amplitudes = DVector::from_iterator(
        n,
        model.joints.iter().zip(home.iter()).map(|(joint, &c)| {
            let room = (joint.limits.upper - margin - c).min(c - joint.limits.lower - margin);
            amplitude.min(room.max(0.0))
        }),
    );
    Ok(Sinusoid {
        center: home.clone(),
        amplitude: amplitudes,
        frequency: DVector::from_element(n, frequency),
    })
}

/// The first limit the nominal leaves: positions and velocities against the model's limits,
/// torques `τ* = RNEA(q*, v*, a*)` against the effort limits. `None` when it stays inside.
pub fn first_limit_excess(
    model: &RobotModel,
    dynamics: &mut dyn Dynamics,
    nominal: &NominalTrajectory,
) -> Result<Option<LimitExcess>, DynamicsError> {
    if model.dof() != dynamics.nv() {
        return Err(DynamicsError::DimensionMismatch {
            what: "robot model joints (one per velocity of the dynamics)",
            expected: dynamics.nv(),
            got: model.dof(),
        });
    }
    let tau = nominal.inverse_dynamics(dynamics)?;
    check_torques(&tau, nominal.len(), dynamics.nv())?;
    let mut worst: Option<(f64, LimitExcess)> = None;
    let mut consider = |ratio: f64, excess: LimitExcess| {
        if ratio > 0.0 && worst.as_ref().is_none_or(|(r, _)| ratio > *r) {
            worst = Some((ratio, excess));
        }
    };
    for (k, tau_k) in tau.iter().enumerate() {
        let time = k as f64 * nominal.ts;
        for (i, joint) in model.joints.iter().enumerate() {
            let limits = &joint.limits;
            let p = nominal.theta[k][i];
            let name = || joint.name.clone();
            if p > limits.upper {
                consider(
                    p - limits.upper,
                    LimitExcess {
                        joint: name(),
                        kind: LimitKind::Position,
                        value: p,
                        limit: limits.upper,
                        time,
                    },
                );
            }
            if p < limits.lower {
                consider(
                    limits.lower - p,
                    LimitExcess {
                        joint: name(),
                        kind: LimitKind::Position,
                        value: p,
                        limit: limits.lower,
                        time,
                    },
                );
            }
            let v = nominal.v[k][i].abs();
            if v > limits.velocity {
                consider(
                    v / limits.velocity - 1.0,
                    LimitExcess {
                        joint: name(),
                        kind: LimitKind::Velocity,
                        value: v,
                        limit: limits.velocity,
                        time,
                    },
                );
            }
            let t = tau_k[i].abs();
            if t > limits.effort {
                consider(
                    t / limits.effort - 1.0,
                    LimitExcess {
                        joint: name(),
                        kind: LimitKind::Effort,
                        value: t,
                        limit: limits.effort,
                        time,
                    },
                );
            }
        }
    }
    Ok(worst.map(|(_, e)| e))
}

#[cfg(test)]
mod sampled_path_tests {
    use super::*;

    #[test]
    fn the_spline_through_a_sampled_sinusoid_matches_it() {
        // 1 kHz samples of 0.3 sin(2π 0.5 t) over 3 s: away from the ends the natural
        // spline's error is O(h⁴) for θ, O(h³) for θ̇ and O(h²) for θ̈ (h²|θ⁗|/12 = 2.4e-6).
        let w = 2.0 * PI * 0.5;
        let t: Vec<f64> = (0..=3000).map(|i| i as f64 * 1e-3).collect();
        let theta = t
            .iter()
            .map(|&t| DVector::from_element(1, 0.3 * (w * t).sin()))
            .collect();
        let path = SampledPath::new(&t, theta, None, None).unwrap();
        assert_eq!(path.duration(), 3.0);
        let mut worst = [0.0f64; 3];
        for k in 100..2900 {
            let t = k as f64 * 0.001 + 0.0004;
            let (p, v, a) = path.evaluate(t);
            let exact = [
                0.3 * (w * t).sin(),
                0.3 * w * (w * t).cos(),
                -0.3 * w * w * (w * t).sin(),
            ];
            for (j, got) in [p[0], v[0], a[0]].iter().enumerate() {
                worst[j] = worst[j].max((got - exact[j]).abs());
            }
        }
        // Measured 7.0e-14, 1.2e-10, 1.1e-6: the bounds are 3× those.
        assert!(worst[0] < 2.1e-13, "θ: {:e}", worst[0]);
        assert!(worst[1] < 3.5e-10, "θ̇: {:e}", worst[1]);
        assert!(worst[2] < 3.2e-6, "θ̈: {:e}", worst[2]);
    }

    #[test]
    fn sampled_velocities_are_interpolated_linearly_and_the_ends_hold() {
        let t = [1.0, 2.0, 4.0];
        let theta = vec![
            DVector::from_element(1, 0.0),
            DVector::from_element(1, 1.0),
            DVector::from_element(1, 3.0),
        ];
        let v = vec![
            DVector::from_element(1, 0.0),
            DVector::from_element(1, 2.0),
            DVector::from_element(1, 4.0),
        ];
        let path = SampledPath::new(&t, theta, Some(v), None).unwrap();
        // Shifted to start at 0: t = 2 is halfway between the samples at 1 and 3 s.
        let (p, v, _) = path.evaluate(2.0);
        assert_eq!(v[0], 3.0);
        assert!((p[0] - 2.0).abs() < 0.5, "{p}");
        // Through the samples exactly, and holding past the ends.
        assert_eq!(path.evaluate(1.0).0[0], 1.0);
        assert_eq!(
            path.evaluate(5.0),
            (
                DVector::from_element(1, 3.0),
                DVector::zeros(1),
                DVector::zeros(1)
            )
        );
        assert_eq!(path.evaluate(-1.0).0[0], 0.0);
        // At the end samples themselves: their own velocity (a reference given with its
        // derivatives starts and ends moving as given).
        assert_eq!(path.evaluate(0.0).1[0], 0.0);
        assert_eq!(
            path.evaluate(3.0),
            (
                DVector::from_element(1, 3.0),
                DVector::from_element(1, 4.0),
                DVector::zeros(1)
            )
        );
    }

    #[test]
    fn the_first_sample_keeps_its_given_velocity_and_acceleration() {
        let t = [0.0, 0.01, 0.02];
        let theta = vec![DVector::from_element(1, 0.1); 3];
        let v = vec![DVector::from_element(1, -0.7); 3];
        let a = vec![DVector::from_element(1, 2.5); 3];
        let path = SampledPath::new(&t, theta, Some(v), Some(a)).unwrap();
        let (p, v, a) = path.evaluate(0.0);
        assert_eq!((p[0], v[0], a[0]), (0.1, -0.7, 2.5));
        let (_, v, a) = path.evaluate(-1e-9);
        assert_eq!((v[0], a[0]), (0.0, 0.0));
    }

    #[test]
    fn bad_samples_are_typed_errors() {
        let one = || vec![DVector::from_element(1, 0.0); 2];
        assert!(matches!(
            SampledPath::new(&[0.0, 0.0], one(), None, None),
            Err(DynamicsError::InvalidParameter {
                what: "sample time",
                ..
            })
        ));
        assert!(matches!(
            SampledPath::new(&[0.0], vec![DVector::zeros(1)], None, None),
            Err(DynamicsError::DimensionMismatch {
                expected: 2,
                got: 1,
                ..
            })
        ));
        assert!(matches!(
            SampledPath::new(
                &[0.0, 1.0],
                vec![DVector::zeros(1), DVector::from_element(1, f64::NAN)],
                None,
                None
            ),
            Err(DynamicsError::NonFinite {
                what: "theta",
                index: 0
            })
        ));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn finite_difference_check(path: &dyn JointPath, t: f64) {
        let h = 1e-5;
        let (p_minus, v_minus, _) = path.evaluate(t - h);
        let (p_plus, v_plus, _) = path.evaluate(t + h);
        let (_, v, a) = path.evaluate(t);
        // Central differences: O(h²) truncation, O(eps/h) rounding → ~1e-8 on unit-scale paths.
        assert!(((&p_plus - &p_minus) / (2.0 * h) - v).amax() < 1e-7);
        assert!(((&v_plus - &v_minus) / (2.0 * h) - a).amax() < 1e-6);
    }

    #[test]
    fn sinusoid_derivatives_are_consistent() {
        let s = Sinusoid {
            center: DVector::from_vec(vec![0.1, -0.4]),
            amplitude: DVector::from_vec(vec![0.3, 0.2]),
            frequency: DVector::from_vec(vec![0.5, 1.3]),
        };
        for t in [0.0, 0.37, 1.9] {
            finite_difference_check(&s, t);
        }
    }

    #[test]
    fn minimum_jerk_hits_waypoints_at_rest() {
        let m = MinimumJerk {
            waypoints: vec![
                DVector::from_vec(vec![0.0, 1.0]),
                DVector::from_vec(vec![0.5, -1.0]),
                DVector::from_vec(vec![0.2, 0.0]),
            ],
            segment_duration: 0.8,
        };
        for (t, w) in [(0.0, 0usize), (0.8, 1), (1.6, 2), (5.0, 2)] {
            let (p, v, a) = m.evaluate(t);
            assert!(
                (p - &m.waypoints[w]).amax() < 1e-12,
                "waypoint {w} at t={t}"
            );
            assert!(v.amax() < 1e-12 && a.amax() < 1e-9);
        }
        for t in [0.13, 0.79, 1.21] {
            finite_difference_check(&m, t);
        }
    }
}
