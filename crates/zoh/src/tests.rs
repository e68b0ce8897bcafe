use super::*;
use nalgebra::{dmatrix, dvector};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, RngSeed};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const EPS: f64 = f64::EPSILON;

fn rel_err(got: &DMatrix<f64>, want: &DMatrix<f64>) -> f64 {
    (got - want).norm() / want.norm()
}

fn random_matrix(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
    DMatrix::from_fn(rows, cols, |_, _| rng.random_range(-1.0..1.0))
}

fn random_vector(n: usize, rng: &mut ChaCha8Rng) -> DVector<f64> {
    DVector::from_fn(n, |_, _| rng.random_range(-1.0..1.0))
}

/// Scales `m` to 1-norm `target`.
fn with_norm(m: DMatrix<f64>, target: f64) -> DMatrix<f64> {
    let n = m.column_iter().map(|c| c.abs().sum()).fold(0.0, f64::max);
    m * (target / n)
}

/// Taylor series summed until the terms stop contributing (fine for ‖m‖ ≤ 5: the largest
/// term is < 5⁵/5! ≈ 26, so cancellation costs at most ~2 digits at the 1e-16 level).
fn taylor(m: &DMatrix<f64>) -> DMatrix<f64> {
    let n = m.nrows();
    let mut sum = DMatrix::identity(n, n);
    let mut term = DMatrix::identity(n, n);
    for k in 1..200 {
        term = &term * m / k as f64;
        sum += &term;
        if term.amax() < 1e-30 * sum.amax() {
            break;
        }
    }
    sum
}

fn degree_of(m: &DMatrix<f64>) -> (usize, i32) {
    let mut w = Expm::new(m.nrows());
    let mut out = DMatrix::zeros(m.nrows(), m.ncols());
    w.expm_into(m, &mut out).unwrap();
    w.last
}

// ---------------------------------------------------------------- the lesson

#[test]
fn double_integrator_matches_the_lesson() {
    for &(ts, inertia) in &[
        (0.02, 1.0),
        (0.005, 1.0),
        (0.1, 0.5),
        (0.02, 3.7),
        (1.0, 2.0),
    ] {
        let ac = dmatrix![0.0, 1.0; 0.0, 0.0];
        let bc = dmatrix![0.0; 1.0 / inertia];
        let zoh = discretize(&ac, &bc, ts).unwrap();
        let a = dmatrix![1.0, ts; 0.0, 1.0];
        let b = dmatrix![ts * ts / (2.0 * inertia); ts / inertia];
        // M is nilpotent (M³ = 0), so every Padé degree is exact up to rounding of a few
        // additions: well inside 1e-15 for entries ≤ 1.
        assert!(
            (&zoh.a - &a).amax() < 1e-15,
            "A at ts={ts}, I={inertia}: {}",
            zoh.a
        );
        assert!(
            (&zoh.b - &b).amax() < 1e-15,
            "B at ts={ts}, I={inertia}: {}",
            zoh.b
        );
    }
}

#[test]
fn lesson_case_is_exact_bitwise_for_a() {
    let ts = 0.02;
    let zoh = discretize(&dmatrix![0.0, 1.0; 0.0, 0.0], &dmatrix![0.0; 1.0], ts).unwrap();
    assert_eq!(zoh.a, dmatrix![1.0, ts; 0.0, 1.0]);
}

#[test]
fn zero_ac_gives_identity_and_scaled_inputs() {
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    for &(nx, nu, ts) in &[(1, 1, 0.01), (3, 2, 0.5), (6, 4, 2.0), (14, 7, 0.005)] {
        let ac = DMatrix::zeros(nx, nx);
        let bc = random_matrix(nx, nu, &mut rng) * 10.0;
        let c = random_vector(nx, &mut rng);
        let z = discretize_affine(&ac, &bc, &c, ts).unwrap();
        assert_eq!(z.a, DMatrix::identity(nx, nx));
        // M² = 0, so e^M = I + M; the only rounding is in forming Ts·Bc and the Padé solve.
        assert!(rel_err(&z.b, &(&bc * ts)) < 4.0 * EPS, "B, nx={nx}");
        let d_want = DMatrix::from_column_slice(nx, 1, (&c * ts).as_slice());
        let d_got = DMatrix::from_column_slice(nx, 1, z.d.as_slice());
        assert!(rel_err(&d_got, &d_want) < 4.0 * EPS, "d, nx={nx}");
    }
}

// ---------------------------------------------------------------- expm closed forms

#[test]
fn expm_of_diagonal_is_entrywise() {
    let lambdas = [-30.0, -5.0, 0.0, 0.3, 2.0, 10.0, 700.0];
    let m = DMatrix::from_diagonal(&DVector::from_row_slice(&lambdas));
    let e = expm(&m).unwrap();
    for (i, l) in lambdas.iter().enumerate() {
        assert_eq!(e[(i, i)], l.exp());
    }
    assert_eq!(e.iter().filter(|x| **x != 0.0).count(), lambdas.len());
}

#[test]
fn expm_of_triangular_two_by_two_matches_closed_form() {
    // [[a, b], [0, c]] ↦ [[eᵃ, b (eᵃ − eᶜ)/(a − c)], [0, eᶜ]]; not diagonal, so Padé runs.
    for &(a, b, c) in &[
        (0.001, 0.002, -0.001),
        (0.3, 1.0, -0.2),
        (3.0, 40.0, -2.0),
        (-20.0, 300.0, -1.0),
    ] {
        let e = expm(&dmatrix![a, b; 0.0, c]).unwrap();
        let (ea, ec): (f64, f64) = (a.exp(), c.exp());
        let want = dmatrix![ea, b * (ea - ec) / (a - c); 0.0, ec];
        // Without squaring the Padé result is accurate to u; with squaring (‖M‖ ≥ 40) the
        // triangular fix-up rewrites every entry of a 2×2 from the closed form: a few ulps.
        let err = rel_err(&e, &want);
        assert!(err < 4.0 * EPS, "({a},{b},{c}): {err:e}");
    }
}

#[test]
fn expm_of_nilpotent_is_the_finite_series() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for &(n, scale) in &[(3, 0.01), (5, 1.0), (6, 10.0), (8, 50.0)] {
        let mut m = random_matrix(n, n, &mut rng) * scale;
        for j in 0..n {
            for i in j..n {
                m[(i, j)] = 0.0; // strictly upper triangular ⇒ Mⁿ = 0
            }
        }
        let mut want = DMatrix::identity(n, n);
        let mut term = DMatrix::identity(n, n);
        for k in 1..n {
            term = &term * &m / k as f64;
            want += &term;
        }
        let err = rel_err(&expm(&m).unwrap(), &want);
        // Finite series up to rounding; where squarings are needed (large scales) the
        // triangular fix-up keeps the diagonal and first superdiagonal exact. Measured ≤ 1.2e-15.
        assert!(err < 1e-14, "n={n}, scale={scale}: {err:e}");
    }
}

#[test]
fn expm_of_rotation_generators() {
    for &theta in &[1e-3, 0.1, 1.0, 2.5, 10.0, 100.0] {
        let e = expm(&dmatrix![0.0, -theta; theta, 0.0]).unwrap();
        let (s, c) = f64::sin_cos(theta);
        let want = dmatrix![c, -s; s, c];
        // Condition of e^M for skew M is ‖M‖: allow a few θ·u.
        let err = rel_err(&e, &want);
        assert!(err < 8.0 * theta.max(1.0) * EPS, "θ={theta}: {err:e}");
    }
    // 3-D: e^{[ω]×} is Rodrigues' rotation about ω by |ω|.
    let w: DVector<f64> = dvector![0.3, -1.2, 2.0];
    let k = dmatrix![0.0, -w[2], w[1]; w[2], 0.0, -w[0]; -w[1], w[0], 0.0];
    let th: f64 = w.norm();
    let want =
        DMatrix::identity(3, 3) + &k * (th.sin() / th) + &k * &k * ((1.0 - th.cos()) / (th * th));
    let e = expm(&k).unwrap();
    assert!(rel_err(&e, &want) < 1e-15);
    assert!((e.transpose() * &e - DMatrix::identity(3, 3)).amax() < 1e-15);
}

#[test]
fn every_pade_degree_matches_the_taylor_series() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    // 1-norms chosen to land in each η band; m = 13 with s = 0 and s > 0 included.
    let cases = [
        (0.005, 3),
        (0.1, 5),
        (0.5, 7),
        (1.5, 9),
        (3.0, 13),
        (5.0, 13),
    ];
    let mut seen = Vec::new();
    for &(norm, _) in &cases {
        let m = with_norm(random_matrix(6, 6, &mut rng), norm);
        let (deg, s) = degree_of(&m);
        seen.push(deg);
        let err = rel_err(&expm(&m).unwrap(), &taylor(&m));
        // Backward error ≤ u by the choice of θ_m; forward ≤ cond·u with cond ≈ ‖M‖ ≤ 5.
        assert!(
            err < 2e-15 * norm.max(1.0),
            "‖M‖₁={norm} (m={deg}, s={s}): {err:e}"
        );
    }
    for want in [3, 5, 7, 9, 13] {
        assert!(seen.contains(&want), "degree {want} never used: {seen:?}");
    }
    // Larger norm needs squaring.
    let big = with_norm(random_matrix(6, 6, &mut rng), 200.0);
    let (deg, s) = degree_of(&big);
    assert_eq!(deg, 13);
    assert!(s >= 4, "s = {s}");
}

#[test]
fn squaring_agrees_with_eigendecomposition_for_symmetric_input() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    for &norm in &[10.0, 100.0, 500.0] {
        let x = random_matrix(8, 8, &mut rng);
        let sym = with_norm(&x + x.transpose(), norm);
        let eig = sym.clone().symmetric_eigen();
        let want = &eig.eigenvectors
            * DMatrix::from_diagonal(&eig.eigenvalues.map(f64::exp))
            * eig.eigenvectors.transpose();
        let err = rel_err(&expm(&sym).unwrap(), &want);
        // Both sides have relative error ≈ ‖M‖·u (the condition number for normal M, and the
        // eigenvalue error of the reference): allow 8‖M‖·u. Measured 3.1e-13 at ‖M‖ = 500.
        assert!(err < 8.0 * norm * EPS, "‖M‖={norm}: {err:e}");
    }
}

// ---------------------------------------------------------------- semigroup (property)

fn seeded(cases: u32) -> Config {
    Config {
        cases,
        rng_algorithm: RngAlgorithm::ChaCha,
        rng_seed: RngSeed::Fixed(0x2e0_5eed),
        failure_persistence: None,
        ..Config::default()
    }
}

proptest! {
    #![proptest_config(seeded(200))]

    /// e^{A(t1+t2)} = e^{A t1} e^{A t2}.
    #[test]
    fn semigroup(
        n in 1usize..9,
        norm in 0.01f64..8.0,
        t1 in 0.01f64..2.0,
        t2 in 0.01f64..2.0,
        seed in any::<u64>(),
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let a = with_norm(random_matrix(n, n, &mut rng), norm);
        let lhs = expm(&(&a * (t1 + t2))).unwrap();
        let e1 = expm(&(&a * t1)).unwrap();
        let e2 = expm(&(&a * t2)).unwrap();
        let rhs = &e1 * &e2;
        // Each exponential is backward stable (error ≤ u in M) so its forward error is about
        // κ·u with κ ≲ ‖A‖·t ≤ 32 here, and the product adds n·u relative to ‖e1‖‖e2‖.
        // Measured relative to ‖e1‖·‖e2‖ (which bounds the product's rounding and ≥ ‖rhs‖):
        // 3 terms · 32 · u ≈ 2e-14; 1e-13 leaves a 5× margin.
        let err = (&lhs - &rhs).norm() / (e1.norm() * e2.norm());
        prop_assert!(err < 1e-13, "err {:e}", err);
    }
}

// ---------------------------------------------------------------- affine term

#[test]
fn affine_term_matches_closed_form_for_invertible_ac() {
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    for &(nx, nu, ts) in &[(2, 1, 0.1), (4, 2, 0.7), (7, 3, 0.05)] {
        // Diagonally shifted so Ac is well conditioned (shift 3 > ‖R‖₂ for entries in ±1).
        let ac = random_matrix(nx, nx, &mut rng) - DMatrix::identity(nx, nx) * 3.0;
        let bc = random_matrix(nx, nu, &mut rng);
        let c = random_vector(nx, &mut rng);
        let z = discretize_affine(&ac, &bc, &c, ts).unwrap();
        let ac_inv = ac.clone().try_inverse().unwrap();
        let a_ts = expm(&(&ac * ts)).unwrap();
        let phi = &ac_inv * (&a_ts - DMatrix::identity(nx, nx)); // ∫₀^Ts e^{Ac s} ds
        let d_want = &phi * &c;
        let b_want = &phi * &bc;
        // e^{Ac·Ts} − I cancels ≈ log10(1/‖Ac·Ts‖) ≤ 1 digit and Ac⁻¹ adds cond(Ac) ≲ 3, so
        // the reference itself is good to ~1e-15 (measured agreement 2.5e-16); allow 1e-14.
        let d_err = (&z.d - &d_want).norm() / d_want.norm();
        assert!(d_err < 1e-14, "d, nx={nx}: {d_err:e}");
        assert!(rel_err(&z.b, &b_want) < 1e-14, "B, nx={nx}");
        assert!(rel_err(&z.a, &a_ts) < 1e-15, "A, nx={nx}");
    }
}

#[test]
fn affine_term_matches_simpson_quadrature_for_singular_ac() {
    // Mechanical structure Ac = [[0, I], [K, D]] with singular K: no Ac⁻¹ available.
    let ac = dmatrix![
        0.0, 0.0, 1.0, 0.0;
        0.0, 0.0, 0.0, 1.0;
        0.0, 0.0, -0.5, 0.2;
        0.0, 3.0, 0.1, -1.0
    ];
    let c = dvector![0.0, 0.0, 0.7, -0.4];
    let bc = dmatrix![0.0; 0.0; 1.0; 0.5];
    let ts = 0.3;
    let z = discretize_affine(&ac, &bc, &c, ts).unwrap();
    // Composite Simpson on [0, Ts] of e^{Ac s}·[c, Bc], with e^{Ac s} from expm of Ac·s.
    let intervals = 400;
    let h = ts / intervals as f64;
    let rhs = DMatrix::from_fn(4, 2, |i, j| if j == 0 { c[i] } else { bc[(i, 0)] });
    let mut integral = DMatrix::zeros(4, 2);
    for k in 0..=intervals {
        let w = if k == 0 || k == intervals {
            1.0
        } else if k % 2 == 1 {
            4.0
        } else {
            2.0
        };
        integral += expm(&(&ac * (k as f64 * h))).unwrap() * &rhs * w;
    }
    integral *= h / 3.0;
    // Simpson error ≤ Ts·h⁴/180·max‖Ac⁴ e^{Ac s}‖ ≈ 0.3·(7.5e-4)⁴/180·~100 ≈ 5e-14; rounding
    // of 400 terms ~ 400·u ≈ 1e-13: allow 1e-12 relative.
    let d_err = (&z.d - integral.column(0)).norm() / integral.column(0).norm();
    let b_err = (&z.b - integral.column(1)).norm() / integral.column(1).norm();
    assert!(d_err < 1e-12, "d: {d_err:e}");
    assert!(b_err < 1e-12, "B: {b_err:e}");
}

// ---------------------------------------------------------------- errors

#[test]
fn invalid_sample_times_are_rejected() {
    let ac = dmatrix![0.0, 1.0; 0.0, 0.0];
    let bc = dmatrix![0.0; 1.0];
    let c = dvector![0.0, 0.0];
    for ts in [0.0, -0.0, -1.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        match discretize(&ac, &bc, ts) {
            Err(ZohError::InvalidSampleTime { ts: got }) => {
                assert!(got.to_bits() == ts.to_bits());
            }
            other => panic!("ts = {ts}: {other:?}"),
        }
        assert!(matches!(
            discretize_affine(&ac, &bc, &c, ts),
            Err(ZohError::InvalidSampleTime { .. })
        ));
    }
    let msg = discretize(&ac, &bc, 0.0).unwrap_err().to_string();
    assert!(msg.contains("must be finite and > 0"), "{msg}");
}

#[test]
fn shape_errors_name_the_argument() {
    let ac = DMatrix::<f64>::zeros(2, 2);
    let bc = DMatrix::<f64>::zeros(2, 1);
    let c = DVector::<f64>::zeros(2);
    assert_eq!(
        discretize(&DMatrix::zeros(2, 3), &bc, 0.1),
        Err(ZohError::NotSquare {
            what: "ac",
            rows: 2,
            cols: 3
        })
    );
    assert_eq!(
        discretize(&ac, &DMatrix::zeros(3, 1), 0.1),
        Err(ZohError::DimensionMismatch {
            what: "bc",
            expected: (2, 1),
            got: (3, 1)
        })
    );
    assert_eq!(
        discretize_affine(&ac, &bc, &DVector::zeros(3), 0.1),
        Err(ZohError::DimensionMismatch {
            what: "c",
            expected: (2, 1),
            got: (3, 1)
        })
    );
    assert_eq!(
        expm(&DMatrix::zeros(4, 1)),
        Err(ZohError::NotSquare {
            what: "m",
            rows: 4,
            cols: 1
        })
    );
    // Workspace: inputs and outputs checked against (nx, nu).
    let mut zoh = Zoh::new(2, 1);
    let (mut a, mut b, mut d) = (
        DMatrix::zeros(2, 2),
        DMatrix::zeros(2, 1),
        DVector::zeros(2),
    );
    assert_eq!(
        zoh.discretize_affine_into(&DMatrix::zeros(3, 3), &bc, &c, 0.1, &mut a, &mut b, &mut d),
        Err(ZohError::DimensionMismatch {
            what: "ac",
            expected: (2, 2),
            got: (3, 3)
        })
    );
    assert_eq!(
        zoh.discretize_affine_into(&ac, &DMatrix::zeros(2, 2), &c, 0.1, &mut a, &mut b, &mut d),
        Err(ZohError::DimensionMismatch {
            what: "bc",
            expected: (2, 1),
            got: (2, 2)
        })
    );
    let mut b_wrong = DMatrix::zeros(2, 3);
    assert_eq!(
        zoh.discretize_affine_into(&ac, &bc, &c, 0.1, &mut a, &mut b_wrong, &mut d),
        Err(ZohError::DimensionMismatch {
            what: "b (output)",
            expected: (2, 1),
            got: (2, 3)
        })
    );
    let mut d_wrong = DVector::zeros(5);
    assert_eq!(
        zoh.discretize_affine_into(&ac, &bc, &c, 0.1, &mut a, &mut b, &mut d_wrong),
        Err(ZohError::DimensionMismatch {
            what: "d (output)",
            expected: (2, 1),
            got: (5, 1)
        })
    );
    let mut w = Expm::new(3);
    let mut out = DMatrix::zeros(3, 3);
    assert_eq!(
        w.expm_into(&DMatrix::zeros(2, 2), &mut out),
        Err(ZohError::DimensionMismatch {
            what: "m",
            expected: (3, 3),
            got: (2, 2)
        })
    );
}

#[test]
fn non_finite_entries_are_located() {
    let ac = dmatrix![0.0, 1.0, 0.0; 0.0, 0.0, 1.0; -1.0, -2.0, -3.0];
    let bc = dmatrix![0.0, 1.0; 0.0, 0.0; 1.0, 0.5];
    let c = dvector![0.1, 0.2, 0.3];
    let mut bad_ac = ac.clone();
    bad_ac[(2, 1)] = f64::NAN;
    assert_eq!(
        discretize_affine(&bad_ac, &bc, &c, 0.01),
        Err(ZohError::NonFinite {
            what: "ac",
            row: 2,
            col: 1
        })
    );
    let mut bad_bc = bc.clone();
    bad_bc[(1, 1)] = f64::INFINITY;
    assert_eq!(
        discretize(&ac, &bad_bc, 0.01),
        Err(ZohError::NonFinite {
            what: "bc",
            row: 1,
            col: 1
        })
    );
    let mut bad_c = c.clone();
    bad_c[2] = f64::NEG_INFINITY;
    assert_eq!(
        discretize_affine(&ac, &bc, &bad_c, 0.01),
        Err(ZohError::NonFinite {
            what: "c",
            row: 2,
            col: 0
        })
    );
    let mut bad_m = DMatrix::<f64>::zeros(4, 4);
    bad_m[(0, 3)] = f64::NAN;
    assert_eq!(
        expm(&bad_m),
        Err(ZohError::NonFinite {
            what: "m",
            row: 0,
            col: 3
        })
    );
    let msg = discretize_affine(&bad_ac, &bc, &c, 0.01)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("ac[(2, 1)]"), "{msg}");
}

#[test]
fn huge_norms_overflow_instead_of_returning_inf() {
    // Unstable mode e^{800} ≈ 1e347 > f64::MAX: the result itself is not finite.
    let ac = dmatrix![800.0, 1.0; 0.0, 790.0];
    let bc = dmatrix![0.0; 1.0];
    match discretize(&ac, &bc, 1.0) {
        Err(ZohError::Overflow { norm_ts }) => assert!(norm_ts >= 791.0),
        other => panic!("{other:?}"),
    }
    // Diagonal shortcut overflows too.
    assert!(matches!(
        expm(&dmatrix![710.0, 0.0; 0.0, 1.0]),
        Err(ZohError::Overflow { .. })
    ));
    // Absurd norm (would need ~60 squarings): refused up front.
    let ac = dmatrix![0.0, 1e18; -1e18, 0.0];
    assert!(matches!(
        discretize(&ac, &bc, 1.0),
        Err(ZohError::Overflow { .. })
    ));
    // Finite Ac·Ts that overflows when formed.
    let ac = dmatrix![0.0, 1e300; 0.0, 0.0];
    match discretize(&ac, &bc, 1e10) {
        Err(ZohError::Overflow { norm_ts }) => assert_eq!(norm_ts, f64::INFINITY),
        other => panic!("{other:?}"),
    }
    let msg = discretize(&dmatrix![800.0, 1.0; 0.0, 790.0], &bc, 1.0)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("reduce Ts"), "{msg}");
}

#[test]
fn stiff_triangular_input_keeps_its_slow_mode_exact() {
    // ‖M‖ = 1e6 needs ~18 squarings; plain squaring would lose ~1e-11 in e^{−1} (backward
    // error u·‖M‖), the triangular fix-up recomputes the diagonal and first off-diagonal.
    let (l1, l2, t) = (-1e6f64, -1.0f64, 3.0);
    let want_12 = t * (l2.exp() - l1.exp()) / (l2 - l1);
    let e = expm(&dmatrix![l1, t; 0.0, l2]).unwrap();
    assert_eq!(e[(0, 0)], l1.exp());
    assert_eq!(e[(1, 1)], l2.exp());
    assert!((e[(0, 1)] - want_12).abs() < 2.0 * EPS * want_12);
    assert_eq!(e[(1, 0)], 0.0);
    let e = expm(&dmatrix![l1, 0.0; t, l2]).unwrap();
    assert_eq!(e[(1, 1)], l2.exp());
    assert!((e[(1, 0)] - want_12).abs() < 2.0 * EPS * want_12);
    // The same through ZOH: the augmented matrix of triangular Ac is triangular too.
    let z = discretize(&dmatrix![l1, t; 0.0, l2], &dmatrix![0.0; 1.0], 1.0).unwrap();
    assert_eq!(z.a[(1, 1)], l2.exp());
    assert!((z.b[(1, 0)] - (1.0 - l2.exp())).abs() < 2.0 * EPS);
    // Close eigenvalues use the sinh form of the divided difference (no cancellation).
    let (a, b) = (2.0f64, 2.0 + 1e-9);
    let e = expm(&dmatrix![a * 64.0, 64.0; 0.0, b * 64.0]).unwrap();
    let want = 64.0 * (64.0 * (a + b) / 2.0).exp() * ((32.0 * (b - a)).sinh() / (32.0 * (b - a)));
    assert!(
        (e[(0, 1)] - want).abs() < 4.0 * EPS * want,
        "{:e}",
        (e[(0, 1)] - want) / want
    );
}

// ---------------------------------------------------------------- workspace

#[test]
fn workspace_equals_allocating_path_bitwise_and_is_reusable() {
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    let (nx, nu) = (14, 7);
    let mut zoh = Zoh::new(nx, nu);
    assert_eq!((zoh.nx(), zoh.nu()), (nx, nu));
    let mut a = DMatrix::zeros(nx, nx);
    let mut b = DMatrix::zeros(nx, nu);
    let mut d = DVector::zeros(nx);
    // Different norms exercise different degrees; the workspace keeps no state between calls.
    for &(scale, ts) in &[(1.0, 0.005), (50.0, 0.02), (0.01, 0.001), (3.0, 0.5)] {
        let ac = random_matrix(nx, nx, &mut rng) * scale;
        let bc = random_matrix(nx, nu, &mut rng);
        let c = random_vector(nx, &mut rng);
        zoh.discretize_affine_into(&ac, &bc, &c, ts, &mut a, &mut b, &mut d)
            .unwrap();
        let fresh = discretize_affine(&ac, &bc, &c, ts).unwrap();
        assert_eq!(a, fresh.a);
        assert_eq!(b, fresh.b);
        assert_eq!(d, fresh.d);
        // Without c: zero rows/columns add exact zeros, so A and B are bit-identical.
        let plain = discretize(&ac, &bc, ts).unwrap();
        let affine_zero = discretize_affine(&ac, &bc, &DVector::zeros(nx), ts).unwrap();
        assert_eq!(plain.a, affine_zero.a);
        assert_eq!(plain.b, affine_zero.b);
        assert_eq!(affine_zero.d, DVector::zeros(nx));
        // The c column does not change A or B either (it only feeds d).
        assert!(rel_err(&plain.a, &fresh.a) < 1e-15);
        assert!(rel_err(&plain.b, &fresh.b) < 1e-15);
    }
}

#[test]
fn errors_leave_outputs_untouched() {
    let mut zoh = Zoh::new(2, 1);
    let mut a = DMatrix::from_element(2, 2, 7.0);
    let mut b = DMatrix::from_element(2, 1, 7.0);
    let mut d = DVector::from_element(2, 7.0);
    let ac = dmatrix![900.0, 1.0; 0.0, 900.0];
    let r = zoh.discretize_affine_into(
        &ac,
        &dmatrix![0.0; 1.0],
        &dvector![0.0, 0.0],
        1.0,
        &mut a,
        &mut b,
        &mut d,
    );
    assert!(matches!(r, Err(ZohError::Overflow { .. })));
    assert!(a.iter().chain(b.iter()).chain(d.iter()).all(|x| *x == 7.0));
}

#[test]
fn empty_and_scalar_sizes() {
    assert_eq!(expm(&DMatrix::zeros(0, 0)).unwrap().shape(), (0, 0));
    assert_eq!(expm(&dmatrix![0.5]).unwrap()[(0, 0)], 0.5f64.exp());
    // nx = 1: scalar ZOH, a = e^{λTs}, b = (e^{λTs} − 1)/λ · bc.
    let (l, ts) = (-2.0f64, 0.3);
    let z = discretize(&dmatrix![l], &dmatrix![1.5], ts).unwrap();
    // A couple of ulps of values ≈ 0.5.
    assert!((z.a[(0, 0)] - (l * ts).exp()).abs() < 2.5e-16);
    assert!((z.b[(0, 0)] - ((l * ts).exp() - 1.0) / l * 1.5).abs() < 2.5e-16);
    // nu = 0 is allowed (autonomous system).
    let z = discretize(&dmatrix![l], &DMatrix::zeros(1, 0), ts).unwrap();
    assert_eq!(z.b.shape(), (1, 0));
}

/// The augmented matrix of `ẋ = Ac x + Bc u + c` times `ts` (what `Zoh` exponentiates).
fn augmented(ac: &DMatrix<f64>, bc: &DMatrix<f64>, c: &DVector<f64>, ts: f64) -> DMatrix<f64> {
    let (nx, nu) = (ac.nrows(), bc.ncols());
    let mut m = DMatrix::zeros(nx + nu + 1, nx + nu + 1);
    m.view_mut((0, 0), (nx, nx)).copy_from(&(ac * ts));
    m.view_mut((0, nx), (nx, nu)).copy_from(&(bc * ts));
    m.view_mut((0, nx + nu), (nx, 1)).copy_from(&(c * ts));
    m
}

/// The ZOH workspace works on the first nx rows only (the others are zero in every power)
/// and must give the full algorithm's exponential bit for bit, at every Padé degree and
/// with scaling, for dense, triangular (chain of integrators) and diagonal `Ac`, with and
/// without the affine term.
#[test]
fn zoh_on_the_nonzero_rows_equals_the_full_exponential_bit_for_bit() {
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let mut degrees = std::collections::BTreeSet::new();
    for case in 0..60 {
        let (nx, nu) = (2 + case % 13, 1 + case % 7);
        let mut ac = random_matrix(nx, nx, &mut rng);
        match case % 3 {
            // Upper triangular: the closed-form diagonal fix runs on the full matrix.
            1 => ac.fill_lower_triangle(0.0, 1),
            2 => ac = DMatrix::from_diagonal(&ac.diagonal()),
            _ => {}
        }
        let bc = random_matrix(nx, nu, &mut rng);
        let c = random_vector(nx, &mut rng);
        // ‖M‖ from 1e-3 to 1e2: degrees 3 … 13 and squarings.
        let ts = 10f64.powf(-3.0 + 5.0 * (case as f64) / 59.0);
        let full = expm(&augmented(&ac, &bc, &c, ts)).expect("finite");
        degrees.insert(degree_of(&augmented(&ac, &bc, &c, ts)));
        let mut zoh = Zoh::new(nx, nu);
        let (mut a, mut b, mut d) = (
            DMatrix::zeros(nx, nx),
            DMatrix::zeros(nx, nu),
            DVector::zeros(nx),
        );
        zoh.discretize_affine_into(&ac, &bc, &c, ts, &mut a, &mut b, &mut d)
            .expect("finite");
        assert_eq!(a, full.view((0, 0), (nx, nx)), "case {case}: A");
        assert_eq!(b, full.view((0, nx), (nx, nu)), "case {case}: B");
        assert_eq!(d, full.view((0, nx + nu), (nx, 1)), "case {case}: d");
        // Without the affine term: the entries of the full exponential with c = 0.
        let no_drift = expm(&augmented(&ac, &bc, &DVector::zeros(nx), ts)).expect("finite");
        zoh.discretize_into(&ac, &bc, ts, &mut a, &mut b)
            .expect("finite");
        assert_eq!(a, no_drift.view((0, 0), (nx, nx)), "case {case}: A, c = 0");
        assert_eq!(b, no_drift.view((0, nx), (nx, nu)), "case {case}: B, c = 0");
    }
    let pade: std::collections::BTreeSet<usize> = degrees.iter().map(|(m, _)| *m).collect();
    assert!(
        [3, 5, 7, 9, 13].iter().all(|m| pade.contains(m)),
        "degrees covered: {degrees:?}"
    );
    assert!(
        degrees.iter().any(|(_, s)| *s > 0),
        "no squaring: {degrees:?}"
    );
}

/// The AVX2 kernels only run wider: they round like the baseline ones.
#[test]
fn avx2_and_baseline_kernels_round_alike() {
    let mut rng = ChaCha8Rng::seed_from_u64(78);
    for case in 0..12 {
        let m = with_norm(
            random_matrix(22, 22, &mut rng),
            10f64.powf(-2.0 + 4.0 * case as f64 / 11.0),
        );
        let fast = expm(&m).expect("finite");
        let portable = crate::dense::with_portable_kernels(|| expm(&m)).expect("finite");
        assert_eq!(fast, portable, "case {case}");
    }
}

/// The degree 3 / 5 choice forms M⁴ and M⁶ only when a norm bound cannot settle it; it must
/// still be SciPy's rule on `η₁ = max(‖M⁴‖^¼, ‖M⁶‖^⅙)` as this crate's kernels compute it.
/// Matrices are scaled so that `η₁` sits just below, at and just above θ₃ and θ₅, where a
/// wrong bound would flip the choice: dense, ZOH-shaped (through the zero-row workspace),
/// near multiples of `I` (tight bounds, ℓ₃ = 0), weighted 4-cycles (`‖M⁶‖^⅙ > ‖M⁴‖^¼`, so
/// a rule that ignored M⁶ fails) and nonnegative circulants (submultiplicativity exact up to
/// rounding) stepped ulp by ulp across θ.
#[test]
fn degree_choice_is_the_exact_eta1_rule_near_the_thresholds() {
    use crate::dense::{matmul, matvec, norm1};
    use crate::expm::{ELL_COEFF, THETA};
    let product = |a: &DMatrix<f64>, b: &DMatrix<f64>| {
        let n = a.nrows();
        let mut c = DMatrix::zeros(n, n);
        matmul(n, a.as_slice(), b.as_slice(), c.as_mut_slice(), false);
        c
    };
    let eta1 = |m: &DMatrix<f64>| {
        let n = m.nrows();
        let m2 = product(m, m);
        let m4 = product(&m2, &m2);
        let m6 = product(&m4, &m2);
        norm1(n, m4.as_slice())
            .powf(0.25)
            .max(norm1(n, m6.as_slice()).powf(1.0 / 6.0))
    };
    // ℓ_m as the workspace evaluates it: |M|^p·1 against |M|·1 (row sums).
    let ell = |m: &DMatrix<f64>, p: u32, coeff: f64, two_m: f64| -> i32 {
        let n = m.nrows();
        let abs = m.abs();
        let mut w = DVector::from_element(n, 1.0);
        let mut next = DVector::zeros(n);
        matvec(n, abs.as_slice(), w.as_slice(), next.as_mut_slice());
        let norm_a = next.max();
        for _ in 1..p {
            std::mem::swap(&mut w, &mut next);
            matvec(n, abs.as_slice(), w.as_slice(), next.as_mut_slice());
        }
        ((next.max() / norm_a / coeff).log2() / two_m)
            .ceil()
            .max(0.0) as i32
    };
    let want_degree = |m: &DMatrix<f64>| {
        let eta = eta1(m);
        if eta < THETA[0] && ell(m, 7, ELL_COEFF[0], 6.0) == 0 {
            3
        } else if eta < THETA[1] && ell(m, 11, ELL_COEFF[1], 10.0) == 0 {
            5
        } else {
            7
        }
    };
    let mut rng = ChaCha8Rng::seed_from_u64(79);
    let mut chosen = std::collections::BTreeMap::new();
    let mut d6_above_d4 = 0;
    let mut check = |m: &DMatrix<f64>, top: usize, what: &str| {
        let mut w = Expm::with_zero_rows(m.nrows(), top);
        let mut out = DMatrix::zeros(m.nrows(), m.ncols());
        w.expm_into(m, &mut out).expect("finite");
        let (deg, _) = w.last;
        assert_eq!(deg.min(7), want_degree(m), "{what}: η₁ = {:e}", eta1(m));
        *chosen.entry(deg.min(7)).or_insert(0) += 1;
    };
    for case in 0..90 {
        let n_case = 5 + case % 4;
        let (base, top) = match case % 5 {
            0 => (random_matrix(n_case, n_case, &mut rng), n_case),
            1 => {
                // ZOH-shaped: [[0, I, 0], [K, D, B], [0, 0, 0]] (zero rows, second order).
                let nq = 2 + case % 6;
                let mut ac = DMatrix::zeros(2 * nq, 2 * nq);
                ac.view_mut((0, nq), (nq, nq)).fill_with_identity();
                ac.view_mut((nq, 0), (nq, 2 * nq))
                    .copy_from(&(random_matrix(nq, 2 * nq, &mut rng) * 30.0));
                let bc = random_matrix(2 * nq, nq, &mut rng) * 5.0;
                (augmented(&ac, &bc, &DVector::zeros(2 * nq), 1.0), 2 * nq)
            }
            2 => (
                DMatrix::identity(n_case, n_case) + random_matrix(n_case, n_case, &mut rng) * 0.01,
                n_case,
            ),
            3 => {
                // Weighted 4-cycle: M⁴ = (Π w) I, while M² keeps the uneven weights.
                let mut m = DMatrix::zeros(4, 4);
                for i in 0..3 {
                    m[(i, i + 1)] = rng.random_range(1.0..10.0);
                }
                m[(3, 0)] = rng.random_range(0.01..1.0);
                (m, 4)
            }
            _ => {
                // Nonnegative circulant with unit row and column sums.
                let row: Vec<f64> = (0..n_case).map(|_| rng.random_range(0.1..1.0)).collect();
                let sum: f64 = row.iter().sum();
                let m =
                    DMatrix::from_fn(n_case, n_case, |i, j| row[(j + n_case - i) % n_case] / sum);
                (m, n_case)
            }
        };
        let e = eta1(&base);
        let b2 = product(&base, &base);
        let b4 = product(&b2, &b2);
        if e > 1.01 * norm1(base.nrows(), b4.as_slice()).powf(0.25) {
            d6_above_d4 += 1;
        }
        let theta = THETA[(case / 5) % 2];
        let factor = [0.999, 1.0, 1.001][(case / 10) % 3];
        check(
            &(&base * (theta * factor / e)),
            top,
            &format!("case {case}"),
        );
        if case % 5 == 4 {
            // Ulp by ulp across θ: where a bound without rounding margin would be wrong.
            let mut s = theta / e;
            for _ in 0..60 {
                s = f64::from_bits(s.to_bits() - 1);
            }
            for step in 0..120 {
                check(&(&base * s), top, &format!("case {case}, ulp step {step}"));
                s = f64::from_bits(s.to_bits() + 1);
            }
        }
    }
    // Both thresholds were crossed from both sides, and M⁶ decided some cases.
    for deg in [3, 5, 7] {
        assert!(chosen.get(&deg).copied().unwrap_or(0) >= 2, "{chosen:?}");
    }
    assert!(
        d6_above_d4 >= 10,
        "{d6_above_d4} cases with ‖M⁶‖^⅙ > ‖M⁴‖^¼"
    );
}
