//! `recede_mpc::solve_dare` against SciPy's `scipy.linalg.solve_discrete_are`.
//!
//! Needs the project's Python environment (`make test` creates `.venv`); the test fails,
//! rather than skips, when it is missing.
mod common;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use recede_mpc::nalgebra::DMatrix;
use recede_mpc::solve_dare;

use common::run_python;

const EPS: f64 = f64::EPSILON;

/// `K_∞` of the lesson's joint as the README prints it (12 decimals).
const K_INF_README: [f64; 2] = [-9.467093672155, -5.281739638040];

/// `‖Q + AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA − P‖_F / ‖P‖_F`, by the definition (explicit
/// inverse), for SciPy's `P` and for ours alike.
fn relative_residual(c: &Case, p: &DMatrix<f64>) -> f64 {
    let s_inv = (&c.r + c.b.transpose() * p * &c.b)
        .try_inverse()
        .expect("R + BᵀPB ≻ 0");
    let bpa = c.b.transpose() * p * &c.a;
    let res = &c.q + c.a.transpose() * p * &c.a - bpa.transpose() * s_inv * bpa - p;
    res.norm() / p.norm()
}

/// `‖L⁻¹‖` for `L(X) = X − A_clᵀ X A_cl` (Frobenius on X): the DARE's linearization at its
/// stabilizing solution, so a `P` with residual `Res` lies `≈ L⁻¹(Res)` from it.
fn stein_inverse_norm(a_cl: &DMatrix<f64>) -> f64 {
    let n = a_cl.nrows();
    let at = a_cl.transpose();
    let kron = DMatrix::from_fn(n * n, n * n, |i, j| at[(i / n, j / n)] * at[(i % n, j % n)]);
    let sv = (DMatrix::identity(n * n, n * n) - kron).singular_values();
    1.0 / sv.min()
}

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
    // The README's K_∞ is the lesson's gain rounded to 12 decimals, by SciPy and by us.
    assert_eq!(cases[0].name, "lesson double integrator");
    let ours = solve_dare(&cases[0].a, &cases[0].b, &cases[0].q, &cases[0].r)
        .expect("solvable")
        .k;
    for (who, k) in [("SciPy", &reference[0].1), ("recede", &ours)] {
        for (j, want) in K_INF_README.iter().enumerate() {
            assert!(
                (k[(0, j)] - want).abs() <= 0.5e-12,
                "{who}: K_∞ = {k} vs the README's {K_INF_README:?}"
            );
        }
    }
    let mut worst: (f64, String) = (0.0, String::new());
    for (c, (p_ref, k_ref)) in cases.iter().zip(&reference) {
        let dare = solve_dare(&c.a, &c.b, &c.q, &c.r)
            .unwrap_or_else(|e| panic!("{}: solve_dare failed: {e}", c.name));
        let n = c.a.nrows();
        let ep = (&dare.p - p_ref).norm() / p_ref.norm();
        let ek = (&dare.k - k_ref).norm() / k_ref.norm().max(f64::MIN_POSITIVE);
        // Both residuals evaluated here. Ours is roundoff: ~n·eps to evaluate (measured
        // ≤ 1.8 n·eps); SciPy's is up to ~30× larger.
        let (ours, scipy) = (relative_residual(c, &dare.p), relative_residual(c, p_ref));
        assert!(
            ours <= 4.0 * n as f64 * EPS,
            "{}: our DARE residual {ours:e}",
            c.name
        );
        // Each solution lies ≈ L⁻¹(Res) from the exact one, so
        // ‖ΔP‖ ≤ ‖L⁻¹‖(‖Res‖ + ‖Res'‖) + the f64 rounding of P, and to first order
        // ΔK = −S⁻¹BᵀΔP A_cl; 1.5× for the roundoff in evaluating the residuals. Measured
        // ≤ 0.72 of these first-order bounds (P) and ≤ 0.22 (K); the worst difference is
        // 8.3e-14 (the 14 × 7 arm-like case).
        let a_cl = &c.a + &c.b * k_ref;
        let dp = stein_inverse_norm(&a_cl) * (ours + scipy) + EPS;
        let s_inv_bt = (&c.r + c.b.transpose() * p_ref * &c.b)
            .try_inverse()
            .expect("R + BᵀPB ≻ 0")
            * c.b.transpose();
        let dk = s_inv_bt.norm() * a_cl.norm() * dp * p_ref.norm() / k_ref.norm() + EPS;
        assert!(
            ep <= 1.5 * dp && ek <= 1.5 * dk,
            "{}: |ΔP|/|P| = {ep:e} (bound {dp:e}), |ΔK|/|K| = {ek:e} (bound {dk:e}); residuals {ours:e} (ours), {scipy:e} (SciPy)",
            c.name,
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
