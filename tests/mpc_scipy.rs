//! `recede_mpc::solve_dare` against SciPy's `scipy.linalg.solve_discrete_are`.
//!
//! Needs the project's Python environment (`make test` creates `.venv`); the test fails,
//! rather than skips, when it is missing.
mod common;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use recede_mpc::nalgebra::DMatrix;
use recede_mpc::{dare_residual, solve_dare};

/// Relative Frobenius tolerance on P and K. Both solvers return the stabilizing solution
/// to backward-stable accuracy; they differ by rounding amplified by the DARE's condition
/// number, which for the families below (closed-loop spectral radius ≤ ~0.999) stays
/// below ~1e4, so agreement is ~1e-12; 1e-9 leaves margin and still catches a wrong
/// (non-stabilizing or unconverged) solution, which differs at 1e-3 or worse.
const TOL: f64 = 1e-9;

use common::run_python;

fn rows(m: &DMatrix<f64>) -> serde_json::Value {
    serde_json::Value::from(
        m.row_iter()
            .map(|r| r.iter().copied().collect::<Vec<f64>>())
            .collect::<Vec<_>>(),
    )
}

fn from_rows(v: &serde_json::Value, r: usize, c: usize) -> DMatrix<f64> {
    let rows = v.as_array().expect("a matrix is a list of rows");
    assert_eq!(
        rows.len(),
        r,
        "SciPy returned {} rows, expected {r}",
        rows.len()
    );
    DMatrix::from_fn(r, c, |i, j| {
        rows[i][j]
            .as_f64()
            .unwrap_or_else(|| panic!("SciPy returned a non-number at ({i}, {j}): {}", rows[i][j]))
    })
}

struct Case {
    name: String,
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    q: DMatrix<f64>,
    r: DMatrix<f64>,
}

/// Runs `python/reference/dare_ref.py` once on all cases; returns (P, K) per case.
fn scipy_dare(cases: &[Case]) -> Vec<(DMatrix<f64>, DMatrix<f64>)> {
    let request: Vec<serde_json::Value> = cases
        .iter()
        .map(|c| serde_json::json!({ "A": rows(&c.a), "B": rows(&c.b), "Q": rows(&c.q), "R": rows(&c.r) }))
        .collect();
    let reply = run_python("reference/dare_ref.py", &serde_json::Value::from(request));
    let reply = reply.as_array().expect("dare_ref.py prints a list");
    assert_eq!(reply.len(), cases.len());
    reply
        .iter()
        .zip(cases)
        .map(|(v, c)| {
            let (n, m) = (c.a.nrows(), c.b.ncols());
            (from_rows(&v["P"], n, n), from_rows(&v["K"], m, n))
        })
        .collect()
}

fn random(rng: &mut ChaCha8Rng, r: usize, c: usize) -> DMatrix<f64> {
    DMatrix::from_fn(r, c, |_, _| rng.random_range(-1.0..1.0))
}

fn cases() -> Vec<Case> {
    let mut out = Vec::new();
    // The lesson's double integrator.
    let ts = 0.02;
    out.push(Case {
        name: "lesson double integrator".into(),
        a: DMatrix::from_row_slice(2, 2, &[1.0, ts, 0.0, 1.0]),
        b: DMatrix::from_row_slice(2, 1, &[0.5 * ts * ts, ts]),
        q: DMatrix::from_diagonal(&recede_mpc::nalgebra::DVector::from_vec(vec![10.0, 1.0])),
        r: DMatrix::from_element(1, 1, 0.1),
    });
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    // A 7-DOF arm-like model: coupled double integrators under ZOH at 5 ms (14 × 7),
    // with a random SPD inertia and a small position/velocity coupling.
    {
        let (nq, ts) = (7, 0.005);
        let l = random(&mut rng, nq, nq);
        let m_inv = (&l * l.transpose() + DMatrix::identity(nq, nq))
            .try_inverse()
            .expect("SPD");
        let kq = random(&mut rng, nq, nq) * 2.0;
        let kv = random(&mut rng, nq, nq) * 0.5;
        let mut a = DMatrix::identity(2 * nq, 2 * nq);
        a.view_mut((0, nq), (nq, nq))
            .copy_from(&(DMatrix::identity(nq, nq) * ts));
        a.view_mut((nq, 0), (nq, nq)).copy_from(&(&kq * ts));
        let mut avv = a.view_mut((nq, nq), (nq, nq));
        avv += &kv * ts;
        let mut b = DMatrix::zeros(2 * nq, nq);
        b.view_mut((0, 0), (nq, nq))
            .copy_from(&(&m_inv * (0.5 * ts * ts)));
        b.view_mut((nq, 0), (nq, nq)).copy_from(&(&m_inv * ts));
        let mut q = DMatrix::identity(2 * nq, 2 * nq) * 1.0;
        q.view_mut((0, 0), (nq, nq))
            .copy_from(&(DMatrix::identity(nq, nq) * 100.0));
        out.push(Case {
            name: "14x7 arm-like".into(),
            a,
            b,
            q,
            r: DMatrix::identity(nq, nq) * 0.01,
        });
    }
    // Random systems, sizes 2..=14, some unstable, PD and rank-deficient Q.
    for n in 2..=14usize {
        for variant in 0..3 {
            let m = rng.random_range(1..=n.min(7));
            let radius = [0.8, 1.1, 1.4][variant];
            let a = random(&mut rng, n, n) * (radius * (3.0 / n as f64).sqrt());
            let b = random(&mut rng, n, m);
            let c = random(&mut rng, if variant == 2 { 1.max(n / 2) } else { n }, n);
            let q = if variant == 2 {
                c.transpose() * &c // PSD, rank n/2: detectable generically
            } else {
                c.transpose() * &c + DMatrix::identity(n, n) * 0.1
            };
            let d = random(&mut rng, m, m);
            let r = d.transpose() * &d + DMatrix::identity(m, m) * 0.5;
            out.push(Case {
                name: format!("random n={n} m={m} variant {variant}"),
                a,
                b,
                q,
                r,
            });
        }
    }
    out
}

#[test]
fn dare_matches_scipy() {
    let cases = cases();
    let reference = scipy_dare(&cases);
    assert!(cases.iter().any(|c| c.a.nrows() == 14 && c.b.ncols() == 7));
    let mut worst: (f64, String) = (0.0, String::new());
    for (c, (p_ref, k_ref)) in cases.iter().zip(&reference) {
        let dare = solve_dare(&c.a, &c.b, &c.q, &c.r)
            .unwrap_or_else(|e| panic!("{}: solve_dare failed: {e}", c.name));
        let ep = (&dare.p - p_ref).norm() / p_ref.norm();
        let ek = (&dare.k - k_ref).norm() / k_ref.norm().max(f64::MIN_POSITIVE);
        // SciPy's own residual, for the report when the two disagree.
        let scipy_res = dare_residual(&c.a, &c.b, &c.q, &c.r, p_ref).expect("sizes agree");
        assert!(
            ep <= TOL && ek <= TOL,
            "{}: |ΔP|/|P| = {ep:e}, |ΔK|/|K| = {ek:e} (our residual {:e}, SciPy's {scipy_res:e})",
            c.name,
            dare.residual
        );
        if ep.max(ek) > worst.0 {
            worst = (ep.max(ek), c.name.clone());
        }
    }
    println!(
        "{} cases; worst relative difference {:e} ({})",
        cases.len(),
        worst.0,
        worst.1
    );
}
