//! `recede_zoh::expm` and the ZOH blocks against SciPy's `scipy.linalg.expm`.
//!
//! Needs the project's Python environment (`make test` creates `.venv`); the test fails,
//! rather than skips, when it is missing.
mod common;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use recede_zoh::nalgebra::{DMatrix, DVector};
use recede_zoh::{discretize_affine, expm};

/// Frobenius ‖ours − scipy‖ / ‖scipy‖ allowed per family of test matrices. Both are
/// backward-stable scaling-and-squaring codes choosing the same (m, s); they differ by
/// rounding in the products and the solve, which the condition number of e^M amplifies from
/// u = 1.1e-16. Each bound is ~3× the worst measured against SciPy 1.17.1 for this seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Family {
    /// ‖M‖₁ 1e-3 … 8: measured worst 4.9e-15 (n = 5, ‖M‖₁ = 7.5), next 3.6e-16.
    Ordinary,
    /// ‖M‖₁ 1e2 … 1e3 with 5–9 squarings: measured worst 3.05e-13 (skew, n = 2), 3.03e-13
    /// (general, n = 2), at most 1.2e-13 for n ≥ 4.
    Large,
    /// Eigenvalues −1e-3 … −1e4: measured worst 3.5e-13 (n = 12), where both codes are
    /// ~3e-13 from the exponential computed in 60-digit arithmetic.
    Stiff,
    /// Augmented ZOH matrices of mechanical linearizations: measured worst 6.1e-16 (whole
    /// exponential) and 6.0e-16 (the blocks `[A, B, d]`), nq = 7, Ts = 0.1.
    Zoh,
}

impl Family {
    fn tolerance(self) -> f64 {
        match self {
            Family::Ordinary => 1.5e-14,
            Family::Large | Family::Stiff => 1e-12,
            Family::Zoh => 2e-15,
        }
    }
}

use common::run_python;

fn rows(m: &DMatrix<f64>) -> serde_json::Value {
    serde_json::Value::from(
        m.row_iter()
            .map(|r| r.iter().copied().collect::<Vec<f64>>())
            .collect::<Vec<_>>(),
    )
}

fn from_rows(v: &serde_json::Value, n: usize) -> DMatrix<f64> {
    let rows = v.as_array().expect("expm result is a list of rows");
    assert_eq!(
        rows.len(),
        n,
        "SciPy returned {} rows, expected {n}",
        rows.len()
    );
    DMatrix::from_fn(n, n, |i, j| {
        rows[i][j]
            .as_f64()
            .unwrap_or_else(|| panic!("SciPy returned a non-number at ({i}, {j}): {}", rows[i][j]))
    })
}

/// Runs `python/reference/expm_ref.py` once on all matrices.
fn scipy_expm(ms: &[DMatrix<f64>]) -> Vec<DMatrix<f64>> {
    let request = serde_json::json!({ "matrices": ms.iter().map(rows).collect::<Vec<_>>() });
    let reply = run_python("reference/expm_ref.py", &request);
    let results = reply["expm"].as_array().expect("reply has \"expm\"");
    assert_eq!(results.len(), ms.len());
    results
        .iter()
        .zip(ms)
        .map(|(r, m)| from_rows(r, m.nrows()))
        .collect()
}

fn uniform(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
    DMatrix::from_fn(rows, cols, |_, _| rng.random_range(-1.0..1.0))
}

fn norm1(m: &DMatrix<f64>) -> f64 {
    m.column_iter().map(|c| c.abs().sum()).fold(0.0, f64::max)
}

fn with_norm(m: DMatrix<f64>, target: f64) -> DMatrix<f64> {
    let n = norm1(&m);
    m * (target / n)
}

/// Log-uniform in [lo, hi].
fn log_uniform(lo: f64, hi: f64, rng: &mut ChaCha8Rng) -> f64 {
    (rng.random_range(lo.ln()..hi.ln())).exp()
}

/// Well-conditioned non-orthogonal basis: I + 0.3·R/√n has cond ≲ 3.
fn basis(n: usize, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
    DMatrix::identity(n, n) + uniform(n, n, rng) * (0.3 / (n as f64).sqrt())
}

/// One continuous linearization `(Ac, Bc, c)` with the mechanical structure
/// `Ac = [[0, I], [K, D]]`, `Bc = [[0], [M⁻¹]]` of `nq` joints, plus the affine term.
fn mechanical(nq: usize, rng: &mut ChaCha8Rng) -> (DMatrix<f64>, DMatrix<f64>, DVector<f64>) {
    let nx = 2 * nq;
    let mut ac = DMatrix::zeros(nx, nx);
    ac.view_mut((0, nq), (nq, nq)).fill_with_identity();
    ac.view_mut((nq, 0), (nq, nq))
        .copy_from(&(uniform(nq, nq, rng) * 50.0));
    ac.view_mut((nq, nq), (nq, nq))
        .copy_from(&(uniform(nq, nq, rng) * 5.0));
    let l = uniform(nq, nq, rng);
    let minv = &l * l.transpose() * 20.0 + DMatrix::identity(nq, nq);
    let mut bc = DMatrix::zeros(nx, nq);
    bc.view_mut((nq, 0), (nq, nq)).copy_from(&minv);
    let c = DVector::from_fn(nx, |_, _| rng.random_range(-1.0..1.0));
    (ac, bc, c)
}

fn augmented(ac: &DMatrix<f64>, bc: &DMatrix<f64>, c: &DVector<f64>, ts: f64) -> DMatrix<f64> {
    let (nx, nu) = (ac.nrows(), bc.ncols());
    let n = nx + nu + 1;
    let mut m = DMatrix::zeros(n, n);
    m.view_mut((0, 0), (nx, nx)).copy_from(&(ac * ts));
    m.view_mut((0, nx), (nx, nu)).copy_from(&(bc * ts));
    m.view_mut((0, nx + nu), (nx, 1)).copy_from(&(c * ts));
    m
}

#[test]
fn expm_and_zoh_agree_with_scipy() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5c19e);
    let mut cases: Vec<(String, Family, DMatrix<f64>)> = Vec::new();

    // Ordinary: every size 2..=22, 1-norms 1e-3..8 (all Padé degrees, few squarings).
    for n in 2..=22 {
        for _ in 0..3 {
            let norm = log_uniform(1e-3, 8.0, &mut rng);
            cases.push((
                format!("ordinary n={n} ‖M‖₁={norm:.3e}"),
                Family::Ordinary,
                with_norm(uniform(n, n, &mut rng), norm),
            ));
        }
    }
    // Large norm 1e2..1e3: degree 13 with 5..9 squarings. The skew-dominated half keeps
    // e^M bounded; the general half has e^M up to ~e^{200}.
    for n in (2..=22).step_by(2) {
        let norm = log_uniform(1e2, 1e3, &mut rng);
        let r = uniform(n, n, &mut rng);
        let skew = &r - r.transpose() + uniform(n, n, &mut rng) * 0.05;
        cases.push((
            format!("large skew n={n} ‖M‖₁={norm:.0}"),
            Family::Large,
            with_norm(skew, norm),
        ));
        let norm = log_uniform(1e2, 1e3, &mut rng);
        // Shifted so the rightmost eigenvalue stays moderate and e^M finite.
        let shift = DMatrix::identity(n, n) * norm * 0.2;
        let general = with_norm(uniform(n, n, &mut rng), norm) - shift;
        cases.push((
            format!("large general n={n} ‖M‖₁={:.0}", norm1(&general)),
            Family::Large,
            general,
        ));
    }
    // Stiff: eigenvalues −1e-3 … −1e4 (7 decades) in a well-conditioned non-orthogonal basis.
    for n in [2, 5, 8, 12, 16, 22] {
        let v = basis(n, &mut rng);
        let v_inv = v.clone().try_inverse().expect("basis is well conditioned");
        let lambdas = DVector::from_fn(n, |i, _| {
            -(10f64).powf(-3.0 + 7.0 * i as f64 / (n - 1) as f64)
        });
        let m = &v * DMatrix::from_diagonal(&lambdas) * &v_inv;
        cases.push((
            format!("stiff n={n} ‖M‖₁={:.1e}", norm1(&m)),
            Family::Stiff,
            m,
        ));
    }
    // Augmented ZOH matrices of mechanical linearizations, nq = 1..7 (up to Panda's 22×22).
    let mut zoh_cases = Vec::new();
    for nq in 1..=7 {
        for &ts in &[0.001, 0.005, 0.02, 0.1] {
            let (ac, bc, c) = mechanical(nq, &mut rng);
            let m = augmented(&ac, &bc, &c, ts);
            cases.push((
                format!("zoh nq={nq} ts={ts} ‖M‖₁={:.2e}", norm1(&m)),
                Family::Zoh,
                m,
            ));
            zoh_cases.push((cases.len() - 1, ac, bc, c, ts));
        }
    }

    let matrices: Vec<DMatrix<f64>> = cases.iter().map(|(_, _, m)| m.clone()).collect();
    let reference = scipy_expm(&matrices);

    let mut failures = Vec::new();
    let mut worst = (0.0f64, String::new());
    for ((label, family, m), want) in cases.iter().zip(&reference) {
        assert!(
            want.iter().all(|x| x.is_finite()),
            "{label}: SciPy result not finite"
        );
        let got = expm(m).unwrap_or_else(|e| panic!("{label}: {e}"));
        let err = (&got - want).norm() / want.norm();
        if err > worst.0 {
            worst = (err, label.clone());
        }
        let tol = family.tolerance();
        if err.is_nan() || err >= tol {
            failures.push(format!("{label}: relative error {err:.3e} (tol {tol:e})"));
        }
    }
    // The ZOH API returns the blocks [[A, B, d]] of SciPy's exponential.
    for (k, ac, bc, c, ts) in &zoh_cases {
        let (nx, nu) = (ac.nrows(), bc.ncols());
        let z = discretize_affine(ac, bc, c, *ts).expect("valid ZOH input");
        let want = &reference[*k];
        let mut got = DMatrix::zeros(nx, nx + nu + 1);
        got.view_mut((0, 0), (nx, nx)).copy_from(&z.a);
        got.view_mut((0, nx), (nx, nu)).copy_from(&z.b);
        got.view_mut((0, nx + nu), (nx, 1)).copy_from(&z.d);
        let want_top = want.rows(0, nx).into_owned();
        let err = (&got - &want_top).norm() / want_top.norm();
        if err.is_nan() || err >= Family::Zoh.tolerance() {
            failures.push(format!(
                "{}: ZOH blocks relative error {err:.3e}",
                cases[*k].0
            ));
        }
        // SciPy's bottom rows are [0, I, 0; 0, 0, 1] up to its rounding: measured worst
        // 1.3e-15 (a few ulps of the squarings at Ts = 0.1).
        let bottom = want.rows(nx, nu + 1).into_owned();
        let mut ideal = DMatrix::zeros(nu + 1, nx + nu + 1);
        ideal
            .view_mut((0, nx), (nu + 1, nu + 1))
            .fill_with_identity();
        let off = (bottom - ideal).amax();
        assert!(
            off < 4e-15,
            "{}: SciPy bottom block off by {off:e}",
            cases[*k].0
        );
    }
    eprintln!(
        "{} matrices vs SciPy: worst relative error {:.3e} ({})",
        cases.len(),
        worst.0,
        worst.1
    );
    assert!(
        failures.is_empty(),
        "disagreement with SciPy:\n{}",
        failures.join("\n")
    );
}
