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
    let mut w = Expm::new(m.nrows()).expect("small size");
    let mut out = DMatrix::zeros(m.nrows(), m.ncols());
    w.expm_into(m, &mut out).unwrap();
    w.last
}

// ---------------------------------------------------------------- the lesson

/// Distance in units in the last place between two finite doubles of the same sign.
fn ulps(a: f64, b: f64) -> u64 {
    a.to_bits().abs_diff(b.to_bits())
}

#[test]
fn double_integrator_matches_the_lesson() {
    for &(ts, inertia) in &[
        (0.02, 1.0),
        (0.005, 1.0),
        (0.1, 0.5),
        (0.02, 3.7),
        (1.0, 2.0),
        (0.001, 0.1),
        (0.005, 2.5),
    ] {
        let ac = dmatrix![0.0, 1.0; 0.0, 0.0];
        let bc = dmatrix![0.0; 1.0 / inertia];
        let zoh = discretize(&ac, &bc, ts).unwrap();
        // M is nilpotent (M³ = 0): A = I + Ac·Ts has no rounding at all.
        assert_eq!(
            zoh.a,
            dmatrix![1.0, ts; 0.0, 1.0],
            "A at ts={ts}, I={inertia}"
        );
        // B = [Ts²/(2I); Ts/I] up to the rounding of either side's few operations: at most one
        // ulp apart (measured: 0 or 1 ulp).
        let b = [ts * ts / (2.0 * inertia), ts / inertia];
        for (i, want) in b.into_iter().enumerate() {
            assert!(
                ulps(zoh.b[i], want) <= 1,
                "B[{i}] at ts={ts}, I={inertia}: {} vs {want}",
                zoh.b[i]
            );
        }
    }
}

/// The lesson's case (Ts = 0.02, I = 1): exactly the matrices `recede lesson` prints.
#[test]
fn lesson_case_is_exact_bitwise() {
    let zoh = discretize(&dmatrix![0.0, 1.0; 0.0, 0.0], &dmatrix![0.0; 1.0], 0.02).unwrap();
    assert_eq!(zoh.a, dmatrix![1.0, 0.02; 0.0, 1.0]);
    assert_eq!(zoh.b, dmatrix![0.0002; 0.02]);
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
        // M² = 0, so e^M = I + M; the only rounding is in forming Ts·Bc and the Padé solve
        // (measured worst 0.50ε).
        assert!(rel_err(&z.b, &(&bc * ts)) < 1.5 * EPS, "B, nx={nx}");
        let d_want = DMatrix::from_column_slice(nx, 1, (&c * ts).as_slice());
        let d_got = DMatrix::from_column_slice(nx, 1, z.d.as_slice());
        assert!(rel_err(&d_got, &d_want) < 1.5 * EPS, "d, nx={nx}");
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
        // triangular fix-up rewrites every entry of a 2×2 from the closed form (measured
        // worst 0.53ε).
        let err = rel_err(&e, &want);
        assert!(err < 1.5 * EPS, "({a},{b},{c}): {err:e}");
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
        // triangular fix-up keeps the diagonal and first superdiagonal exact. Measured worst
        // 1.2e-15 (n = 6, scale 10).
        assert!(err < 3.6e-15, "n={n}, scale={scale}: {err:e}");
    }
}

#[test]
fn expm_of_rotation_generators() {
    for &theta in &[1e-3, 0.1, 1.0, 2.5, 10.0, 100.0] {
        let e = expm(&dmatrix![0.0, -theta; theta, 0.0]).unwrap();
        let (s, c) = f64::sin_cos(theta);
        let want = dmatrix![c, -s; s, c];
        // Condition of e^M for skew M is ‖M‖ = θ: measured worst 0.50·θ·ε.
        let err = rel_err(&e, &want);
        assert!(err < 1.5 * theta.max(1.0) * EPS, "θ={theta}: {err:e}");
    }
    // 3-D: e^{[ω]×} is Rodrigues' rotation about ω by |ω|.
    let w: DVector<f64> = dvector![0.3, -1.2, 2.0];
    let k = dmatrix![0.0, -w[2], w[1]; w[2], 0.0, -w[0]; -w[1], w[0], 0.0];
    let th: f64 = w.norm();
    let want =
        DMatrix::identity(3, 3) + &k * (th.sin() / th) + &k * &k * ((1.0 - th.cos()) / (th * th));
    let e = expm(&k).unwrap();
    // Measured 2.6e-16 and 4.4e-16 (2ε, partly the rounding of eᵀe itself).
    assert!(rel_err(&e, &want) < 8e-16);
    assert!((e.transpose() * &e - DMatrix::identity(3, 3)).amax() < 4.0 * EPS);
}

#[test]
fn every_pade_degree_matches_the_taylor_series() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    // 1-norms that land in each η band (m = 13 with s = 0 twice), with the error bound: the
    // backward error is ≤ u by the choice of θ_m, the forward error ≤ cond·u with cond ≲ ‖M‖;
    // each bound is ~3× the error measured against this Taylor reference.
    let cases = [
        (0.005, (3, 0), 5e-16),  // measured 1.7e-16
        (0.1, (5, 0), 2e-16),    // 6.5e-17
        (0.5, (7, 0), 5e-16),    // 1.6e-16
        (1.5, (9, 0), 9e-16),    // 3.1e-16
        (3.0, (13, 0), 8e-16),   // 2.8e-16
        (5.0, (13, 0), 1.5e-15), // 5.1e-16
    ];
    for (norm, degree, bound) in cases {
        let m = with_norm(random_matrix(6, 6, &mut rng), norm);
        assert_eq!(degree_of(&m), degree, "‖M‖₁={norm}");
        assert_eq!(published_rule(&m, 0.0), degree, "‖M‖₁={norm}");
        let err = rel_err(&expm(&m).unwrap(), &taylor(&m));
        assert!(err < bound, "‖M‖₁={norm} ({degree:?}): {err:e}");
    }
    // Larger norm needs squaring.
    let big = with_norm(random_matrix(6, 6, &mut rng), 200.0);
    let (deg, s) = degree_of(&big);
    assert_eq!((deg, s), published_rule(&big, 0.0));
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
        // Relative to ‖e1‖·‖e2‖ (which bounds the product's rounding and ≥ ‖rhs‖):
        // 3 terms · 32 · u ≈ 1e-14; measured worst 5.9e-15 over the 200 cases.
        let err = (&lhs - &rhs).norm() / (e1.norm() * e2.norm());
        prop_assert!(err < 2e-14, "err {:e}", err);
    }
}

// ---------------------------------------------------------------- affine term

/// The scalar system `ẋ = a x + b u + c`: `A = e^{aTs}`, `B = (e^{aTs} − 1)/a · b`,
/// `d = (e^{aTs} − 1)/a · c`, with `e^x − 1` from `exp_m1` (no cancellation at small aTs).
#[test]
fn scalar_first_order_system_matches_its_closed_form() {
    let (b, c) = (1.5, -0.7);
    for a in [-50.0, -3.0, -1e-3, 1e-7, 0.4, 2.0] {
        for ts in [1e-3, 0.05, 1.0] {
            let z = discretize_affine(&dmatrix![a], &dmatrix![b], &dvector![c], ts).unwrap();
            let x: f64 = a * ts;
            let phi = x.exp_m1() / a;
            for (got, want) in [(z.a[0], x.exp()), (z.b[0], phi * b), (z.d[0], phi * c)] {
                let err = ((got - want) / want).abs();
                // A few roundings on either side: measured worst 1.4ε (B at a = −1e-3,
                // Ts = 1e-3), 1.1ε at a = −50, Ts = 1 (squarings, with the triangular fix-up).
                assert!(err < 4.0 * EPS, "a={a}, ts={ts}: {got} vs {want} ({err:e})");
            }
        }
    }
}

/// A diagonalizable `Ac = V Λ V⁻¹` (V well conditioned, real eigenvalues of both signs):
/// `A = V e^{ΛTs} V⁻¹`, `∫₀^Ts e^{Ac s} ds = V diag((e^{λTs} − 1)/λ) V⁻¹`, in closed form.
#[test]
fn affine_term_matches_the_eigendecomposition_for_invertible_ac() {
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    for &(nx, nu, ts) in &[(2, 1, 0.1), (4, 2, 0.7), (7, 3, 0.05), (7, 3, 2.0)] {
        // cond(V) ≲ 3 for I + 0.3·R/√n with entries of R in ±1.
        let v = DMatrix::identity(nx, nx)
            + random_matrix(nx, nx, &mut rng) * (0.3 / (nx as f64).sqrt());
        let v_inv = v.clone().try_inverse().unwrap();
        let lambda = DVector::from_fn(nx, |i, _| -4.0 + 5.5 * (i as f64 + 0.5) / nx as f64);
        assert!(lambda.iter().all(|l| l.abs() > 0.1));
        let ac = &v * DMatrix::from_diagonal(&lambda) * &v_inv;
        let bc = random_matrix(nx, nu, &mut rng);
        let c = random_vector(nx, &mut rng);
        let z = discretize_affine(&ac, &bc, &c, ts).unwrap();
        let a_want = &v * DMatrix::from_diagonal(&lambda.map(|l| (l * ts).exp())) * &v_inv;
        let phi = &v * DMatrix::from_diagonal(&lambda.map(|l| (l * ts).exp_m1() / l)) * &v_inv;
        let b_want = &phi * &bc;
        let d_want = &phi * &c;
        let d_err = (&z.d - &d_want).norm() / d_want.norm();
        let (a_err, b_err) = (rel_err(&z.a, &a_want), rel_err(&z.b, &b_want));
        // The reference carries cond(V)·u from V⁻¹ and the products (cond(V) ≲ 3): measured
        // worst 7.7e-16 (A at nx = 7, Ts = 2), 6.2e-16 (B), 4.4e-16 (d).
        assert!(a_err < 2.3e-15, "A, nx={nx}, ts={ts}: {a_err:e}");
        assert!(b_err < 1.9e-15, "B, nx={nx}, ts={ts}: {b_err:e}");
        assert!(d_err < 1.4e-15, "d, nx={nx}, ts={ts}: {d_err:e}");
    }
}

/// `B = ∫₀^Ts e^{Ac s} ds Bc` and `d = ∫₀^Ts e^{Ac s} ds c` by composite Simpson, with
/// `e^{Ac s}` a Taylor series summed here, for a mechanical `Ac = [[0, I], [K, D]]` with
/// singular `K` (no `Ac⁻¹`); and the whole `[A, B, d]` against the Taylor series of the
/// augmented matrix.
#[test]
fn affine_term_matches_simpson_quadrature_for_singular_ac() {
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
        integral += taylor(&(&ac * (k as f64 * h))) * &rhs * w;
    }
    integral *= h / 3.0;
    // Simpson's truncation ≤ Ts·h⁴/180·max‖Ac⁴ e^{Ac s}‖ ≈ 0.3·(7.5e-4)⁴/180·~100 ≈ 5e-14
    // dominates (rounding of 401 terms ~1e-15): measured 1.6e-14 (d) and 1.2e-14 (B).
    let d_err = (&z.d - integral.column(0)).norm() / integral.column(0).norm();
    let b_err = (&z.b - integral.column(1)).norm() / integral.column(1).norm();
    assert!(d_err < 5e-14, "d: {d_err:e}");
    assert!(b_err < 5e-14, "B: {b_err:e}");
    // The augmented matrix has ‖M‖₁ = 0.9: its Taylor series is a reference within a few u
    // (measured agreement 1.9e-16).
    let series = taylor(&augmented(&ac, &bc, &c, ts));
    let mut got = DMatrix::zeros(4, 6);
    got.view_mut((0, 0), (4, 4)).copy_from(&z.a);
    got.view_mut((0, 4), (4, 1)).copy_from(&z.b);
    got.view_mut((0, 5), (4, 1)).copy_from(&z.d);
    let err = rel_err(&got, &series.rows(0, 4).into_owned());
    assert!(err < 6e-16, "[A, B, d] vs Taylor: {err:e}");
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
        match discretize_affine(&ac, &bc, &c, ts) {
            Err(ZohError::InvalidSampleTime { ts: got }) => assert_eq!(got.to_bits(), ts.to_bits()),
            other => panic!("ts = {ts}: {other:?}"),
        }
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
    let mut zoh = Zoh::new(2, 1).expect("small size");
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
    let mut w = Expm::new(3).expect("small size");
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
    // The 1-norm reported is that of the augmented M·Ts (column 0).
    assert_eq!(
        discretize(&ac, &bc, 1.0),
        Err(ZohError::Overflow { norm_ts: 800.0 })
    );
    // Diagonal shortcut overflows too.
    assert_eq!(
        expm(&dmatrix![710.0, 0.0; 0.0, 1.0]),
        Err(ZohError::Overflow { norm_ts: 710.0 })
    );
    // Absurd norm (would need ~60 squarings): refused up front.
    let ac = dmatrix![0.0, 1e18; -1e18, 0.0];
    assert_eq!(
        discretize(&ac, &bc, 1.0),
        Err(ZohError::Overflow { norm_ts: 1e18 })
    );
    // Nilpotent (e^M = I + M is finite) but ‖M‖∞ = 1.5·2⁵⁰ > 2⁵⁰ with ‖M‖₁ = 0.75·2⁵⁰:
    // refused up front on the ∞-norm.
    let a = 0.75 * 2f64.powi(50);
    assert_eq!(
        expm(&dmatrix![0.0, a, a; 0.0, 0.0, 0.0; 0.0, 0.0, 0.0]),
        Err(ZohError::Overflow { norm_ts: a })
    );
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
    let mut zoh = Zoh::new(nx, nu).expect("small size");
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
        // The c column does not change A or B either (it only feeds d): the rows and columns
        // of A and B see the same operations with or without it.
        assert_eq!(plain.a, fresh.a);
        assert_eq!(plain.b, fresh.b);
    }
}

#[test]
fn errors_leave_outputs_untouched() {
    let mut zoh = Zoh::new(2, 1).expect("small size");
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
    assert_eq!(r, Err(ZohError::Overflow { norm_ts: 901.0 }));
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
        let mut zoh = Zoh::new(nx, nu).expect("small size");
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
    if !avx2_or_say_skipped("avx2_and_baseline_kernels_round_alike") {
        return;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(78);
    for case in 0..12 {
        let m = with_norm(
            random_matrix(22, 22, &mut rng),
            10f64.powf(-2.0 + 4.0 * case as f64 / 11.0),
        );
        let fast = expm(&m).expect("finite");
        let portable = recede_linalg::with_portable_kernels(|| expm(&m)).expect("finite");
        assert_eq!(fast, portable, "case {case}");
    }
}

// ---------------------------------------------------------------- the Padé degree rule

/// θ₃ … θ₉ of Higham 2005, Table 2.3, with the digits SciPy uses (`_matfuncs_expm.c` and
/// `scipy.sparse.linalg._expm`); θ₁₃ = 4.25 as in both SciPy codes (Higham's table has
/// 5.371920351148152, which Al-Mohy & Higham 2009 lower).
#[allow(clippy::excessive_precision)]
const PUBLISHED_THETA: [f64; 5] = [
    1.495585217958292e-2,
    2.539398330063230e-1,
    9.504178996162932e-1,
    2.097847961257068e0,
    4.25,
];

/// `1/|c_{2m+1}|` of the Padé error series for m = 3, 5, 7, 9, 13 (SciPy's `_ell`).
const PADE_ERROR_RECIPROCAL: [f64; 5] = [
    100800.0,
    10059033600.0,
    4487938430976000.0,
    5914384781877411840000.0,
    113250775606021113483283660800000000.0,
];

fn norm_1(m: &DMatrix<f64>) -> f64 {
    m.column_iter().map(|c| c.abs().sum()).fold(0.0, f64::max)
}

/// `(m, s)` by Al-Mohy & Higham 2009, Algorithm 6.1, with exact 1-norms, as SciPy's
/// `pick_pade_structure` runs it, from the literals above and nalgebra products. Every
/// comparison is shifted by `bias` (relative for η against θ, absolute for the logarithms
/// behind ℓ and s): the rule with `bias = ±1e-12` gives one answer unless the matrix sits
/// within rounding of a threshold.
fn published_rule(m: &DMatrix<f64>, bias: f64) -> (usize, i32) {
    let u = 2f64.powi(-53);
    let ell = |a: &DMatrix<f64>, deg: usize, k: usize| -> i32 {
        let abs = a.abs();
        let mut power = abs.clone();
        for _ in 0..2 * deg {
            power = &power * &abs;
        }
        let alpha = norm_1(&power) / (norm_1(a) * PADE_ERROR_RECIPROCAL[k]);
        ((alpha / u).log2() / (2 * deg) as f64 - bias)
            .ceil()
            .max(0.0) as i32
    };
    let below = |eta: f64, k: usize| eta * (1.0 + bias) < PUBLISHED_THETA[k];
    let m2 = m * m;
    let m4 = &m2 * &m2;
    let m6 = &m4 * &m2;
    let m8 = &m4 * &m4;
    let m10 = &m4 * &m6;
    let d = |p: &DMatrix<f64>, k: f64| norm_1(p).powf(1.0 / k);
    let (d4, d6, d8, d10) = (d(&m4, 4.0), d(&m6, 6.0), d(&m8, 8.0), d(&m10, 10.0));
    let eta1 = d4.max(d6);
    if below(eta1, 0) && ell(m, 3, 0) == 0 {
        return (3, 0);
    }
    if below(eta1, 1) && ell(m, 5, 1) == 0 {
        return (5, 0);
    }
    let eta2 = d6.max(d8);
    if below(eta2, 2) && ell(m, 7, 2) == 0 {
        return (7, 0);
    }
    if below(eta2, 3) && ell(m, 9, 3) == 0 {
        return (9, 0);
    }
    let eta = eta2.min(d8.max(d10));
    let mut s = ((eta / PUBLISHED_THETA[4]).log2() + bias).ceil().max(0.0) as i32;
    s += ell(&(m * 2f64.powi(-s)), 13, 4);
    (13, s)
}

/// `(m, s)` the workspace chose, for a general matrix and, when its rows `top..` are zero,
/// through the zero-row (ZOH) workspace too: both must agree.
fn chosen(m: &DMatrix<f64>, top: usize) -> (usize, i32) {
    let n = m.nrows();
    let mut out = DMatrix::zeros(n, n);
    let mut full = Expm::new(n).expect("small size");
    full.expm_into(m, &mut out).expect("finite");
    let mut rows = Expm::with_zero_rows(n, top).expect("small size");
    rows.expm_into(m, &mut out).expect("finite");
    assert_eq!(
        full.last, rows.last,
        "zero-row workspace, top = {top}:\n{m}"
    );
    full.last
}

/// A weighted 4-cycle (weights 1, 2, 1, 0.5 times `scale`: `‖M⁶‖^⅙ = 2^⅙·‖M⁴‖^¼`, so a rule
/// that skipped M⁶ would choose differently) beside a nilpotent block `[[0, 8], [0, 0]]·scale`
/// (so `‖M‖₁` is 4× any η, and `ℓ_m = 0` with room to spare). Its last row is zero: the
/// ZOH workspace runs it with `top = 5`.
fn cycle_with_nilpotent(scale: f64) -> DMatrix<f64> {
    let mut m = DMatrix::zeros(6, 6);
    for (i, w) in [1.0, 2.0, 1.0, 0.5].into_iter().enumerate() {
        m[(i, (i + 1) % 4)] = w * scale;
    }
    m[(4, 5)] = 8.0 * scale;
    m
}

/// Just below θ_m the workspace takes degree m, just above the next one; just below and
/// above `2^k·θ₁₃` it squares `k` and `k + 1` times. θ_m are the published literals and η is
/// computed here with nalgebra; `1 ∓ 1e-9` is far outside the rounding of η (~1e-15).
#[test]
fn pade_degree_switches_at_the_published_thetas() {
    let base = cycle_with_nilpotent(1.0);
    let m2 = &base * &base;
    let m4 = &m2 * &m2;
    let m6 = &m4 * &m2;
    let m8 = &m4 * &m4;
    let m10 = &m4 * &m6;
    let d = |p: &DMatrix<f64>, k: f64| norm_1(p).powf(1.0 / k);
    let (d4, d6, d8, d10) = (d(&m4, 4.0), d(&m6, 6.0), d(&m8, 8.0), d(&m10, 10.0));
    // The η of each stage of the rule (Al-Mohy & Higham 2009, Algorithm 6.1).
    let eta1 = d4.max(d6);
    let eta2 = d6.max(d8);
    let eta13 = eta2.min(d8.max(d10));
    assert!(
        d6 > 1.1 * d4,
        "the cycle must make M⁶ decide: d4 {d4}, d6 {d6}"
    );
    let cases = [
        (eta1, PUBLISHED_THETA[0], (3, 0), (5, 0)),
        (eta1, PUBLISHED_THETA[1], (5, 0), (7, 0)),
        (eta2, PUBLISHED_THETA[2], (7, 0), (9, 0)),
        (eta2, PUBLISHED_THETA[3], (9, 0), (13, 0)),
        (eta13, PUBLISHED_THETA[4], (13, 0), (13, 1)),
        (eta13, 2.0 * PUBLISHED_THETA[4], (13, 1), (13, 2)),
        (eta13, 8.0 * PUBLISHED_THETA[4], (13, 3), (13, 4)),
        (eta13, 64.0 * PUBLISHED_THETA[4], (13, 6), (13, 7)),
    ];
    for (eta, theta, below, above) in cases {
        for (factor, want) in [(1.0 - 1e-9, below), (1.0 + 1e-9, above)] {
            let m = cycle_with_nilpotent(theta * factor / eta);
            assert_eq!(
                published_rule(&m, 1e-12),
                want,
                "rule, θ = {theta}·{factor}"
            );
            assert_eq!(
                published_rule(&m, -1e-12),
                want,
                "rule, θ = {theta}·{factor}"
            );
            assert_eq!(chosen(&m, 5), want, "η = θ·{factor}, θ = {theta}");
        }
    }
}

/// `(m, s)` that SciPy 1.17's `scipy.linalg._matfuncs_expm.pick_pade_structure` returned
/// for these matrices and their transposes: matrices where ℓ_m evaluated on 1-norms (SciPy,
/// Al-Mohy & Higham) and on ∞-norms choose differently.
#[test]
fn pade_degree_matches_scipy_on_row_scaled_matrices() {
    type Case = (&'static [f64], usize, (usize, i32), (usize, i32));
    let cases: [Case; 6] = [
        (
            &[
                -0.18496773478032472,
                -0.6798439196812942,
                0.35236723004535025,
                -0.6406705943809987,
            ],
            2,
            (7, 0),
            (9, 0),
        ),
        (
            &[
                0.005126046699221465,
                -0.011618100526731274,
                0.0016903126003098546,
                0.01284061977553813,
            ],
            2,
            (5, 0),
            (3, 0),
        ),
        (
            &[
                -0.10433396635264458,
                0.414621608101589,
                0.8514564835033459,
                0.5413656066564196,
            ],
            2,
            (9, 0),
            (7, 0),
        ),
        (
            &[
                77.87097389372084,
                -34.258818932154064,
                -90.82498337415814,
                92.434508214027,
                -139.3895973805202,
                99.4925010974435,
                -0.08288540990077581,
                -0.49653873873371335,
                0.29163211491621205,
            ],
            3,
            (13, 5),
            (13, 6),
        ),
        (
            &[
                -3.1582846781245117e-06,
                -1.2290534981273976e-05,
                1.681685405621296e-05,
                -0.16628491794700948,
                -0.12661505141747367,
                0.0466466498093591,
                -0.1354365173156066,
                -0.10312835422501465,
                -0.21801824579969611,
            ],
            3,
            (5, 0),
            (7, 0),
        ),
        (
            &[
                0.6139006209243586,
                0.050829792074646565,
                -1.2621687097451517,
                -0.3206775151454914,
                1.8508334937773738,
                -0.9980293414343246,
                -0.2813932447401788,
                0.2609357739761581,
                0.4002734789710247,
            ],
            3,
            (9, 0),
            (13, 0),
        ),
    ];
    for (rows, n, want, want_transposed) in cases {
        let m = DMatrix::from_row_slice(n, n, rows);
        assert_eq!(degree_of(&m), want, "{m}");
        assert_eq!(degree_of(&m.transpose()), want_transposed, "transposed {m}");
        assert_eq!(published_rule(&m, 0.0), want, "rule {m}");
        assert_eq!(
            published_rule(&m.transpose(), 0.0),
            want_transposed,
            "rule, transposed {m}"
        );
    }
}

/// The workspace follows the published rule on seeded matrices with rows of very different
/// scale (ℓ_m decides often), general and ZOH-shaped (zero rows, through the zero-row
/// workspace), over every degree and squarings. A matrix within rounding of a threshold
/// (the rule with a bias of ±1e-12 disagrees) is skipped; none were in this seed.
#[test]
fn pade_degree_follows_the_published_rule_on_row_scaled_matrices() {
    let mut rng = ChaCha8Rng::seed_from_u64(80);
    let mut seen = std::collections::BTreeSet::new();
    let mut skipped = 0;
    for case in 0..600 {
        let zoh = case % 2 == 1;
        let (n, top) = if zoh {
            let nx = 1 + case % 8;
            (nx + 1 + case % 4, nx)
        } else {
            let n = 2 + case % 6;
            (n, n)
        };
        let row_scale = DVector::from_fn(n, |_, _| 10f64.powf(rng.random_range(-3.0..3.0)));
        let mut m = DMatrix::from_fn(n, n, |i, _| {
            if i < top {
                row_scale[i] * rng.random_range(-1.0..1.0)
            } else {
                0.0
            }
        });
        let target = 10f64.powf(rng.random_range(-3.0..2.5));
        m *= target / norm_1(&m);
        let want = published_rule(&m, 1e-12);
        if published_rule(&m, -1e-12) != want {
            skipped += 1;
            continue;
        }
        assert_eq!(chosen(&m, top), want, "case {case}:\n{m}");
        seen.insert(want);
    }
    assert_eq!(skipped, 0);
    let degrees: std::collections::BTreeSet<usize> = seen.iter().map(|(m, _)| *m).collect();
    assert!(
        [3, 5, 7, 9, 13].iter().all(|m| degrees.contains(m)),
        "{seen:?}"
    );
    assert!(seen.iter().any(|(_, s)| *s >= 3), "{seen:?}");
}

/// Whether the AVX2 kernels run on this CPU, for the tests that compare them with the
/// baseline ones: without AVX2 both sides would run the baseline kernels, and the test says
/// so on stderr instead of passing without comparing anything.
pub(crate) fn avx2_or_say_skipped(test: &str) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        use recede_linalg::dispatch::has_avx2;
        // The switch the comparison relies on: inside it the baseline kernels run.
        assert!(!recede_linalg::with_portable_kernels(has_avx2));
        if has_avx2() {
            return true;
        }
    }
    eprintln!("{test}: skipped: this CPU lacks AVX2 (both sides would run the baseline kernels)");
    false
}

/// `Stage::new` names the offending block; both workspaces discretize through the trait, and
/// `discretize_stage_into` writes what `discretize_affine_into` writes.
#[test]
fn stages_are_validated_and_both_workspaces_fill_them() {
    let (a, b) = (DMatrix::identity(2, 2), DMatrix::zeros(2, 1));
    assert!(matches!(
        Stage::new(DMatrix::zeros(2, 3), b.clone(), DVector::zeros(2)),
        Err(ZohError::NotSquare {
            what: "A",
            rows: 2,
            cols: 3
        })
    ));
    assert!(matches!(
        Stage::new(a.clone(), DMatrix::zeros(3, 1), DVector::zeros(2)),
        Err(ZohError::DimensionMismatch {
            what: "B",
            expected: (2, 1),
            got: (3, 1)
        })
    ));
    assert!(matches!(
        Stage::new(a.clone(), b.clone(), DVector::from_vec(vec![0.0, f64::NAN])),
        Err(ZohError::NonFinite {
            what: "d",
            row: 1,
            col: 0
        })
    ));
    let linear = Stage::linear(a, b).expect("valid");
    assert_eq!((linear.nx(), linear.nu(), linear.d.amax()), (2, 1, 0.0));

    fn fill(
        zoh: &mut dyn Discretize,
        ac: &DMatrix<f64>,
        bc: &DMatrix<f64>,
        c: &DVector<f64>,
    ) -> Stage {
        let mut stage = Stage::zeros(zoh.nx(), zoh.nu()).expect("small size");
        zoh.discretize_stage_into(ac, bc, c, 0.01, &mut stage)
            .expect("valid input");
        stage
    }
    let ac = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -4.0, -0.4]);
    let bc = DMatrix::from_row_slice(2, 1, &[0.0, 2.0]);
    let c = DVector::from_vec(vec![0.0, 0.3]);
    let general = fill(&mut Zoh::new(2, 1).expect("small size"), &ac, &bc, &c);
    let second = fill(
        &mut SecondOrderZoh::new(1, 1).expect("small size"),
        &ac,
        &bc,
        &c,
    );
    assert_eq!(
        general,
        discretize_affine(&ac, &bc, &c, 0.01).expect("valid")
    );
    // Two algorithms for the same exponential: a few units of roundoff apart.
    assert!((&general.a - &second.a).amax() < 4.0 * f64::EPSILON);
    assert!((&general.b - &second.b).amax() < 4.0 * f64::EPSILON * 0.01);
    assert!((&general.d - &second.d).amax() < 4.0 * f64::EPSILON * 0.01);
}
