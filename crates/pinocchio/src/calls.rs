//! [`PinocchioModel`]'s calls into Pinocchio: inputs checked, then passed as NumPy arrays;
//! results read from NumPy and checked finite. The linear algebra on them is in `numerics.rs`.
use crate::convert::{
    batch_in, check_batch, check_finite, check_len, check_result, read_array, symmetrize_upper,
    vector_in, with_array, with_square_array,
};
use crate::env::python_error;
use crate::error::PinocchioError;
use crate::model::PinocchioModel;
use crate::numerics::{
    assemble, clear_linearization, fit_linearization, inverse_inertia, minus_minv_times,
    symmetrize_minv, write_lower_block,
};
use nalgebra::{DMatrix, DVector};
use numpy::prelude::*;
use numpy::PyArray1;
use pyo3::prelude::*;
use recede_robot::ContinuousLinearization;

impl PinocchioModel {
    /// ABA derivatives at one point, as `(Ac, Bc, f)` (see the crate docs).
    pub fn linearize_point(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
    ) -> Result<ContinuousLinearization, PinocchioError> {
        let mut out = ContinuousLinearization::zeros(self.nv);
        self.linearize_point_into(q, v, tau, &mut out)?;
        Ok(out)
    }

    /// [`Self::linearize_point`] into `out`, which is resized only if its shapes are wrong:
    /// the inputs cross in NumPy arrays the model keeps, the results are read in place
    /// from Pinocchio's arrays. On error `out` is unspecified.
    pub fn linearize_point_into(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
        out: &mut ContinuousLinearization,
    ) -> Result<(), PinocchioError> {
        self.check_point(q, v, "tau", tau)?;
        let nv = self.nv;
        fit_linearization(out, nv);
        let b = self.bridge;
        Python::attach(|py| {
            let ctx = "pinocchio.computeABADerivatives";
            let [q_in, v_in, tau_in] = write_point_inputs(py, &self.point_in, [q, v, tau], ctx)?;
            // Pinocchio's binding itself (no Python frame in between); it returns views of
            // data.ddq_dq, data.ddq_dv and data.Minv, and leaves q̈ in data.ddq.
            let data = self.data.bind(py);
            let result = b
                .pin_aba_derivatives
                .bind(py)
                .call1((self.model.bind(py), data, q_in, v_in, tau_in))
                .map_err(|e| python_error(py, ctx, &e))?;
            let (dq, dv, minv): (Bound<'_, PyAny>, Bound<'_, PyAny>, Bound<'_, PyAny>) =
                result.extract().map_err(|e| python_error(py, ctx, &e))?;
            let ddq = data
                .getattr(pyo3::intern!(py, "ddq"))
                .map_err(|e| python_error(py, "data.ddq", &e))?;
            clear_linearization(out, nv);
            with_array(&dq, &[nv, nv], "data.ddq_dq", |x| {
                write_lower_block(&mut out.ac, nv, 0, x)
            })?;
            with_array(&dv, &[nv, nv], "data.ddq_dv", |x| {
                write_lower_block(&mut out.ac, nv, nv, x)
            })?;
            with_array(&minv, &[nv, nv], "data.Minv", |x| {
                write_lower_block(&mut out.bc, nv, 0, x)
            })?;
            symmetrize_minv(&mut out.bc, nv);
            with_array(&ddq, &[nv], "data.ddq", |x| {
                out.f.rows_mut(nv, nv).copy_from_slice(x)
            })?;
            out.f.rows_mut(0, nv).copy_from(v);
            let what = "computeABADerivatives";
            check_result(what, false, out.ac.as_slice(), 1)?;
            check_result(what, false, out.bc.as_slice(), 1)?;
            check_result(what, false, out.f.as_slice(), 1)
        })
    }

    /// [`Self::linearize_point_into`] at `τ = RNEA(q, v, a)`, from Pinocchio's
    /// inverse-dynamics derivatives at `(q, v, a)` (`computeRNEADerivatives`, no forward
    /// dynamics): with `M = ∂τ/∂a`,
    ///
    /// ```text
    /// ∂q̈/∂q = −M⁻¹ ∂τ/∂q,   ∂q̈/∂v = −M⁻¹ ∂τ/∂v,   Bc = [0; M⁻¹],   f = [v; a],
    /// ```
    ///
    /// the derivatives of `q̈ = M⁻¹(τ − h(q, v))` at fixed `τ`; `M⁻¹ = L⁻ᵀL⁻¹` from the
    /// Cholesky factor `M = LLᵀ`. The same model as the ABA derivatives to roundoff
    /// (`cond(M)·u`), in about three quarters of Pinocchio's time. On error `out` is
    /// unspecified; a mass matrix that is not positive definite is
    /// [`PinocchioError::NotPositiveDefinite`].
    pub fn linearize_at_acceleration_point_into(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        a: &DVector<f64>,
        out: &mut ContinuousLinearization,
    ) -> Result<(), PinocchioError> {
        self.check_point(q, v, "a", a)?;
        let nv = self.nv;
        fit_linearization(out, nv);
        let b = self.bridge;
        let work = &mut self.inertia_work;
        Python::attach(|py| {
            let ctx = "pinocchio.computeRNEADerivatives";
            let [q_in, v_in, a_in] = write_point_inputs(py, &self.point_in, [q, v, a], ctx)?;
            // Views of data.dtau_dq, data.dtau_dv and data.M.
            let result = b
                .pin_rnea_derivatives
                .bind(py)
                .call1((self.model.bind(py), self.data.bind(py), q_in, v_in, a_in))
                .map_err(|e| python_error(py, ctx, &e))?;
            let (dq, dv, m): (Bound<'_, PyAny>, Bound<'_, PyAny>, Bound<'_, PyAny>) =
                result.extract().map_err(|e| python_error(py, ctx, &e))?;
            clear_linearization(out, nv);
            with_square_array(&m, nv, "data.M", |x, row_major| {
                inverse_inertia(x, row_major, nv, work, &mut out.bc)
            })??;
            with_array(&dq, &[nv, nv], "data.dtau_dq", |x| {
                minus_minv_times(&out.bc, nv, x, &mut out.ac, 0)
            })?;
            with_array(&dv, &[nv, nv], "data.dtau_dv", |x| {
                minus_minv_times(&out.bc, nv, x, &mut out.ac, nv)
            })?;
            let (f_q, f_v) = out.f.as_mut_slice().split_at_mut(nv);
            f_q.copy_from_slice(v.as_slice());
            f_v.copy_from_slice(a.as_slice());
            let what = "computeRNEADerivatives";
            check_result(what, false, out.ac.as_slice(), 1)?;
            check_result(what, false, out.bc.as_slice(), 1)
        })
    }

    /// Linearizes at `n` points in one Python call. Column `k` of `q` (`nq × n`), `v`
    /// (`nv × n`) and `tau` (`nv × n`) is point `k`; this column-major layout is exactly the
    /// `(n, nq)` row-major NumPy array, so the inputs cross without reordering.
    pub fn linearize_batch_arrays(
        &mut self,
        q: &DMatrix<f64>,
        v: &DMatrix<f64>,
        tau: &DMatrix<f64>,
    ) -> Result<Vec<ContinuousLinearization>, PinocchioError> {
        let n = q.ncols();
        self.check_points(q, v, "tau", tau)?;
        let nv = self.nv;
        let b = self.bridge;
        Python::attach(|py| {
            let ctx = "pinocchio.computeABADerivatives (batch)";
            let out = b
                .linearize_batch
                .bind(py)
                .call1((
                    self.model.bind(py),
                    self.data.bind(py),
                    batch_in(py, q, "q")?,
                    batch_in(py, v, "v")?,
                    batch_in(py, tau, "tau")?,
                ))
                .map_err(|e| python_error(py, ctx, &e))?;
            let (dq, dv, minv, ddq): (
                Bound<'_, PyAny>,
                Bound<'_, PyAny>,
                Bound<'_, PyAny>,
                Bound<'_, PyAny>,
            ) = out.extract().map_err(|e| python_error(py, ctx, &e))?;
            let dq = read_array(&dq, &[n, nv, nv], "data.ddq_dq (batch)")?;
            let dv = read_array(&dv, &[n, nv, nv], "data.ddq_dv (batch)")?;
            let minv = read_array(&minv, &[n, nv, nv], "data.Minv (batch)")?;
            let ddq = read_array(&ddq, &[n, nv], "data.ddq (batch)")?;
            let nn = nv * nv;
            check_result("computeABADerivatives", true, &dq, nn)?;
            check_result("computeABADerivatives", true, &dv, nn)?;
            check_result("computeABADerivatives", true, &minv, nn)?;
            check_result("computeABADerivatives", true, &ddq, nv)?;
            Ok((0..n)
                .map(|k| {
                    let m = k * nn..(k + 1) * nn;
                    let vk = v.column(k);
                    assemble(
                        nv,
                        vk.as_slice(),
                        &dq[m.clone()],
                        &dv[m.clone()],
                        &minv[m],
                        &ddq[k * nv..(k + 1) * nv],
                    )
                })
                .collect())
        })
    }

    /// `τ = RNEA(q, v, a)` at `n` points (columns); returns `nv × n`.
    pub fn rnea_batch_arrays(
        &mut self,
        q: &DMatrix<f64>,
        v: &DMatrix<f64>,
        a: &DMatrix<f64>,
    ) -> Result<DMatrix<f64>, PinocchioError> {
        self.check_points(q, v, "a", a)?;
        self.call_batch_vectors(
            &self.bridge.rnea_batch,
            "pinocchio.rnea (batch)",
            &[q, v, a],
        )
    }

    /// `q̈ = ABA(q, v, τ)` at `n` points (columns); returns `nv × n`.
    pub fn aba_batch_arrays(
        &mut self,
        q: &DMatrix<f64>,
        v: &DMatrix<f64>,
        tau: &DMatrix<f64>,
    ) -> Result<DMatrix<f64>, PinocchioError> {
        self.check_points(q, v, "tau", tau)?;
        self.call_batch_vectors(
            &self.bridge.aba_batch,
            "pinocchio.aba (batch)",
            &[q, v, tau],
        )
    }

    /// `g(q)` at `n` points (columns); returns `nv × n`.
    pub fn gravity_batch(&mut self, q: &DMatrix<f64>) -> Result<DMatrix<f64>, PinocchioError> {
        check_batch("q", q, self.nq, q.ncols())?;
        self.call_batch_vectors(
            &self.bridge.gravity_batch,
            "pinocchio.computeGeneralizedGravity (batch)",
            &[q],
        )
    }

    /// `M(q)` (symmetrized) at `n` points (columns).
    pub fn mass_matrix_batch(
        &mut self,
        q: &DMatrix<f64>,
    ) -> Result<Vec<DMatrix<f64>>, PinocchioError> {
        check_batch("q", q, self.nq, q.ncols())?;
        let mut out =
            self.call_batch_matrices(&self.bridge.crba_batch, "pinocchio.crba (batch)", &[q])?;
        out.iter_mut().for_each(symmetrize_upper);
        Ok(out)
    }

    /// `C(q, v)` at `n` points (columns).
    pub fn coriolis_batch(
        &mut self,
        q: &DMatrix<f64>,
        v: &DMatrix<f64>,
    ) -> Result<Vec<DMatrix<f64>>, PinocchioError> {
        let n = q.ncols();
        check_batch("q", q, self.nq, n)?;
        check_batch("v", v, self.nv, n)?;
        self.call_batch_matrices(
            &self.bridge.coriolis_batch,
            "pinocchio.computeCoriolisMatrix (batch)",
            &[q, v],
        )
    }

    /// Pinocchio's own `pin.integrate` at `n` points (columns of `q`, `dq`); returns
    /// `nq × n`. A reference for [`Dynamics::integrate`](recede_robot::Dynamics::integrate),
    /// which runs natively.
    pub fn pinocchio_integrate(
        &self,
        q: &DMatrix<f64>,
        dq: &DMatrix<f64>,
    ) -> Result<DMatrix<f64>, PinocchioError> {
        let n = q.ncols();
        check_batch("q", q, self.nq, n)?;
        check_batch("dq", dq, self.nv, n)?;
        self.call_model_batch(
            &self.bridge.integrate_batch,
            "pinocchio.integrate",
            q,
            dq,
            self.nq,
        )
    }

    /// Pinocchio's own `pin.difference(q0, q1)` at `n` points; returns `nv × n`.
    pub fn pinocchio_difference(
        &self,
        q0: &DMatrix<f64>,
        q1: &DMatrix<f64>,
    ) -> Result<DMatrix<f64>, PinocchioError> {
        let n = q0.ncols();
        check_batch("q0", q0, self.nq, n)?;
        check_batch("q1", q1, self.nq, n)?;
        self.call_model_batch(
            &self.bridge.difference_batch,
            "pinocchio.difference",
            q0,
            q1,
            self.nv,
        )
    }

    /// Pinocchio's own `pin.neutral`.
    pub fn pinocchio_neutral(&self) -> Result<DVector<f64>, PinocchioError> {
        Python::attach(|py| {
            let out = self
                .bridge
                .neutral
                .bind(py)
                .call1((self.model.bind(py),))
                .map_err(|e| python_error(py, "pinocchio.neutral", &e))?;
            Ok(DVector::from_vec(read_array(
                &out,
                &[self.nq],
                "pinocchio.neutral",
            )?))
        })
    }

    pub(crate) fn check_point(
        &self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        third: &'static str,
        x: &DVector<f64>,
    ) -> Result<(), PinocchioError> {
        check_len("q", None, self.nq, q.len())?;
        check_len("v", None, self.nv, v.len())?;
        check_len(third, None, self.nv, x.len())?;
        check_finite("q", None, q.as_slice())?;
        check_finite("v", None, v.as_slice())?;
        check_finite(third, None, x.as_slice())
    }

    pub(crate) fn check_points(
        &self,
        q: &DMatrix<f64>,
        v: &DMatrix<f64>,
        third: &'static str,
        x: &DMatrix<f64>,
    ) -> Result<(), PinocchioError> {
        let n = q.ncols();
        check_batch("q", q, self.nq, n)?;
        check_batch("v", v, self.nv, n)?;
        check_batch(third, x, self.nv, n)
    }

    /// Calls `f(model, data, *args)` returning `(n, nv)`; returns `nv × n`.
    fn call_batch_vectors(
        &self,
        f: &Py<PyAny>,
        ctx: &'static str,
        args: &[&DMatrix<f64>],
    ) -> Result<DMatrix<f64>, PinocchioError> {
        let n = args.first().map_or(0, |a| a.ncols());
        let nv = self.nv;
        Python::attach(|py| {
            let out = self.call_with_data(py, f, ctx, args)?;
            let values = read_array(&out, &[n, nv], ctx)?;
            check_result(ctx, true, &values, nv)?;
            Ok(DMatrix::from_vec(nv, n, values))
        })
    }

    /// Calls `f(model, data, *args)` returning `(n, nv, nv)`.
    fn call_batch_matrices(
        &self,
        f: &Py<PyAny>,
        ctx: &'static str,
        args: &[&DMatrix<f64>],
    ) -> Result<Vec<DMatrix<f64>>, PinocchioError> {
        let n = args.first().map_or(0, |a| a.ncols());
        let nv = self.nv;
        Python::attach(|py| {
            let out = self.call_with_data(py, f, ctx, args)?;
            let values = read_array(&out, &[n, nv, nv], ctx)?;
            check_result(ctx, true, &values, nv * nv)?;
            Ok(values
                .chunks_exact((nv * nv).max(1))
                .take(n)
                .map(|m| DMatrix::from_row_slice(nv, nv, m))
                .collect())
        })
    }

    fn call_with_data<'py>(
        &self,
        py: Python<'py>,
        f: &Py<PyAny>,
        ctx: &'static str,
        args: &[&DMatrix<f64>],
    ) -> Result<Bound<'py, PyAny>, PinocchioError> {
        let model = self.model.bind(py);
        let data = self.data.bind(py);
        let f = f.bind(py);
        let result = match args {
            [a] => f.call1((model, data, batch_in(py, a, ctx)?)),
            [a, b] => f.call1((model, data, batch_in(py, a, ctx)?, batch_in(py, b, ctx)?)),
            [a, b, c] => f.call1((
                model,
                data,
                batch_in(py, a, ctx)?,
                batch_in(py, b, ctx)?,
                batch_in(py, c, ctx)?,
            )),
            _ => {
                return Err(PinocchioError::Python {
                    context: ctx.to_owned(),
                    message: format!("unsupported argument count {}", args.len()),
                })
            }
        };
        result.map_err(|e| python_error(py, ctx, &e))
    }

    fn call_model_batch(
        &self,
        f: &Py<PyAny>,
        ctx: &'static str,
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        rows: usize,
    ) -> Result<DMatrix<f64>, PinocchioError> {
        let n = a.ncols();
        Python::attach(|py| {
            let out = f
                .bind(py)
                .call1((
                    self.model.bind(py),
                    batch_in(py, a, ctx)?,
                    batch_in(py, b, ctx)?,
                ))
                .map_err(|e| python_error(py, ctx, &e))?;
            let values = read_array(&out, &[n, rows], ctx)?;
            check_result(ctx, true, &values, rows)?;
            Ok(DMatrix::from_vec(rows, n, values))
        })
    }

    /// Calls a Pinocchio function `f(model, data, *args)` at one point, returning an array
    /// of `shape`.
    pub(crate) fn call_single(
        &mut self,
        f: &Py<PyAny>,
        ctx: &'static str,
        args: &[&DVector<f64>],
        shape: &[usize],
    ) -> Result<Vec<f64>, PinocchioError> {
        Python::attach(|py| {
            let model = self.model.bind(py);
            let data = self.data.bind(py);
            let f = f.bind(py);
            let arr = |x: &DVector<f64>| vector_in(py, x.as_slice());
            let result = match args {
                [a] => f.call1((model, data, arr(a))),
                [a, b] => f.call1((model, data, arr(a), arr(b))),
                [a, b, c] => f.call1((model, data, arr(a), arr(b), arr(c))),
                _ => {
                    return Err(PinocchioError::Python {
                        context: ctx.to_owned(),
                        message: format!("unsupported argument count {}", args.len()),
                    })
                }
            }
            .map_err(|e| python_error(py, ctx, &e))?;
            let values = read_array(&result, shape, ctx)?;
            check_result(ctx, false, &values, 1)?;
            Ok(values)
        })
    }
}

/// The model's NumPy input arrays of [`PinocchioModel::linearize_point_into`].
pub(crate) fn point_inputs(py: Python<'_>, nq: usize, nv: usize) -> [Py<PyArray1<f64>>; 3] {
    [nq, nv, nv].map(|n| PyArray1::<f64>::zeros(py, n, false).unbind())
}

/// Copies one point's three vectors into the model's NumPy input arrays (see
/// [`point_inputs`]) and returns them bound, for Pinocchio's call.
fn write_point_inputs<'py>(
    py: Python<'py>,
    arrays: &[Py<PyArray1<f64>>; 3],
    values: [&DVector<f64>; 3],
    ctx: &str,
) -> Result<[Bound<'py, PyArray1<f64>>; 3], PinocchioError> {
    let inputs = arrays.each_ref().map(|a| a.bind(py).clone());
    for (array, values) in inputs.iter().zip(values) {
        // SAFETY: the GIL is held and these arrays never leave this model: no other
        // reference to their data exists while it is written.
        let slice = unsafe { array.as_slice_mut() }.map_err(|e| PinocchioError::Python {
            context: ctx.to_owned(),
            message: format!("input array: {e}"),
        })?;
        slice.copy_from_slice(values.as_slice());
    }
    Ok(inputs)
}
