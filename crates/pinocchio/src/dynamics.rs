//! [`Dynamics`] for [`PinocchioModel`], on its inherent methods: the trait's owned results
//! and per-point batches, with [`PinocchioError`] converted to [`DynamicsError`].
use crate::convert::{check_finite, check_len, symmetrize_upper};
use crate::error::PinocchioError;
use crate::model::PinocchioModel;
use nalgebra::{DMatrix, DVector};
use recede_robot::{ContinuousLinearization, Dynamics, DynamicsError, JointKind};

/// Gathers `(q, v, x)` points into three matrices whose columns are the points.
fn to_dmatrix_columns(
    points: &[(DVector<f64>, DVector<f64>, DVector<f64>)],
    rows: [usize; 3],
    names: [&'static str; 3],
) -> Result<[DMatrix<f64>; 3], PinocchioError> {
    let n = points.len();
    let mut out = [
        DMatrix::zeros(rows[0], n),
        DMatrix::zeros(rows[1], n),
        DMatrix::zeros(rows[2], n),
    ];
    for (k, p) in points.iter().enumerate() {
        for (i, x) in [&p.0, &p.1, &p.2].into_iter().enumerate() {
            check_len(names[i], Some(k), rows[i], x.len())?;
            out[i].column_mut(k).copy_from(x);
        }
    }
    Ok(out)
}

impl Dynamics for PinocchioModel {
    fn nq(&self) -> usize {
        self.nq
    }

    fn duplicate(&self) -> Result<Option<Box<dyn Dynamics + Send>>, DynamicsError> {
        Ok(Some(Box::new(PinocchioModel::duplicate(self)?)))
    }

    fn nv(&self) -> usize {
        self.nv
    }

    fn integrate(
        &self,
        q: &DVector<f64>,
        dq: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError> {
        let mut out = DVector::zeros(self.nq);
        self.integrate_into(q.as_slice(), dq.as_slice(), out.as_mut_slice())?;
        Ok(out)
    }

    fn difference(
        &self,
        q0: &DVector<f64>,
        q1: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError> {
        let mut out = DVector::zeros(self.nv);
        self.difference_into(q0.as_slice(), q1.as_slice(), out.as_mut_slice())?;
        Ok(out)
    }

    fn integrate_into(
        &self,
        q: &DVector<f64>,
        dq: &DVector<f64>,
        out: &mut DVector<f64>,
    ) -> Result<(), DynamicsError> {
        Ok(PinocchioModel::integrate_into(
            self,
            q.as_slice(),
            dq.as_slice(),
            out.as_mut_slice(),
        )?)
    }

    fn difference_into(
        &self,
        q0: &DVector<f64>,
        q1: &DVector<f64>,
        out: &mut DVector<f64>,
    ) -> Result<(), DynamicsError> {
        Ok(PinocchioModel::difference_into(
            self,
            q0.as_slice(),
            q1.as_slice(),
            out.as_mut_slice(),
        )?)
    }

    fn neutral(&self) -> DVector<f64> {
        let mut q = DVector::zeros(self.nq);
        for j in self
            .joints
            .iter()
            .filter(|j| j.kind == JointKind::Continuous)
        {
            q[j.idx_q] = 1.0; // (cos 0, sin 0)
        }
        q
    }

    fn aba(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError> {
        self.check_point(q, v, "tau", tau)?;
        let b = self.bridge;
        let out = self.call_single(&b.pin_aba, "pinocchio.aba", &[q, v, tau], &[self.nv])?;
        Ok(DVector::from_vec(out))
    }

    fn rnea(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        a: &DVector<f64>,
    ) -> Result<DVector<f64>, DynamicsError> {
        self.check_point(q, v, "a", a)?;
        let b = self.bridge;
        let out = self.call_single(&b.pin_rnea, "pinocchio.rnea", &[q, v, a], &[self.nv])?;
        Ok(DVector::from_vec(out))
    }

    fn mass_matrix(&mut self, q: &DVector<f64>) -> Result<DMatrix<f64>, DynamicsError> {
        check_len("q", None, self.nq, q.len())?;
        check_finite("q", None, q.as_slice())?;
        let nv = self.nv;
        let b = self.bridge;
        let out = self.call_single(&b.pin_crba, "pinocchio.crba", &[q], &[nv, nv])?;
        let mut m = DMatrix::from_row_slice(nv, nv, &out);
        symmetrize_upper(&mut m);
        Ok(m)
    }

    fn coriolis(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
    ) -> Result<DMatrix<f64>, DynamicsError> {
        check_len("q", None, self.nq, q.len())?;
        check_len("v", None, self.nv, v.len())?;
        check_finite("q", None, q.as_slice())?;
        check_finite("v", None, v.as_slice())?;
        let nv = self.nv;
        let b = self.bridge;
        let out = self.call_single(
            &b.pin_coriolis,
            "pinocchio.computeCoriolisMatrix",
            &[q, v],
            &[nv, nv],
        )?;
        Ok(DMatrix::from_row_slice(nv, nv, &out))
    }

    fn gravity(&mut self, q: &DVector<f64>) -> Result<DVector<f64>, DynamicsError> {
        check_len("q", None, self.nq, q.len())?;
        check_finite("q", None, q.as_slice())?;
        let b = self.bridge;
        let out = self.call_single(
            &b.pin_gravity,
            "pinocchio.computeGeneralizedGravity",
            &[q],
            &[self.nv],
        )?;
        Ok(DVector::from_vec(out))
    }

    fn linearize(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
    ) -> Result<ContinuousLinearization, DynamicsError> {
        Ok(self.linearize_point(q, v, tau)?)
    }

    fn linearize_into(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        tau: &DVector<f64>,
        out: &mut ContinuousLinearization,
    ) -> Result<(), DynamicsError> {
        Ok(self.linearize_point_into(q, v, tau, out)?)
    }

    fn linearize_at_acceleration_into(
        &mut self,
        q: &DVector<f64>,
        v: &DVector<f64>,
        a: &DVector<f64>,
        _tau: &DVector<f64>,
        out: &mut ContinuousLinearization,
    ) -> Result<(), DynamicsError> {
        Ok(self.linearize_at_acceleration_point_into(q, v, a, out)?)
    }

    fn linearize_batch(
        &mut self,
        points: &[(DVector<f64>, DVector<f64>, DVector<f64>)],
    ) -> Result<Vec<ContinuousLinearization>, DynamicsError> {
        let [q, v, tau] =
            to_dmatrix_columns(points, [self.nq, self.nv, self.nv], ["q", "v", "tau"])?;
        Ok(self.linearize_batch_arrays(&q, &v, &tau)?)
    }

    fn aba_batch(
        &mut self,
        points: &[(DVector<f64>, DVector<f64>, DVector<f64>)],
    ) -> Result<Vec<DVector<f64>>, DynamicsError> {
        let [q, v, tau] =
            to_dmatrix_columns(points, [self.nq, self.nv, self.nv], ["q", "v", "tau"])?;
        let a = self.aba_batch_arrays(&q, &v, &tau)?;
        Ok(a.column_iter().map(|c| c.into_owned()).collect())
    }

    fn rnea_batch(
        &mut self,
        points: &[(DVector<f64>, DVector<f64>, DVector<f64>)],
    ) -> Result<Vec<DVector<f64>>, DynamicsError> {
        let [q, v, a] = to_dmatrix_columns(points, [self.nq, self.nv, self.nv], ["q", "v", "a"])?;
        let tau = self.rnea_batch_arrays(&q, &v, &a)?;
        Ok(tau.column_iter().map(|c| c.into_owned()).collect())
    }
}
