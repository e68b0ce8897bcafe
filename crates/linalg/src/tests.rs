//! Each kernel against nalgebra (within the sum's error bound) and the AVX2 builds against
//! the baseline ones.

mod strided {
    use crate::cholesky::spd_inverse_general;
    #[cfg(target_arch = "x86_64")]
    use crate::dispatch::has_avx2_fma;
    use crate::gemm::{gemm_generic, LOWER_PANEL};
    use crate::*;
    use nalgebra::{DMatrix, DVector};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(rng: &mut ChaCha8Rng, r: usize, c: usize) -> DMatrix<f64> {
        DMatrix::from_fn(r, c, |_, _| rng.random_range(-1.0..1.0))
    }

    /// Sums of ≤ 600 products of entries ≤ 1 in magnitude (typical size ~√600): a few
    /// hundred ulps at most.
    const TOL: f64 = 1e-12;

    #[test]
    fn gemm_matches_nalgebra_for_every_tile_shape_and_stride() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for &(m, n, k) in &[
            (1, 1, 1),
            (3, 2, 5),
            (4, 4, 4),
            (7, 7, 14),
            (8, 5, 3),
            (14, 14, 14),
            (17, 9, 0),
            (14, 1, 14),
            (29, 13, 40),
            // Deeper than one k chunk (KC = 256) of the AVX2 kernel.
            (9, 6, 600),
        ] {
            let a = random(&mut rng, m, k);
            let b = random(&mut rng, k, n);
            let bt = b.transpose();
            let c0 = random(&mut rng, m, n);
            for (alpha, beta) in [(1.0, 0.0), (-0.5, 1.0), (2.0, -3.0)] {
                let expected = &a * &b * alpha + &c0 * beta;
                let mut c = c0.clone();
                gemm(
                    alpha,
                    View::mat(&a),
                    View::mat(&b),
                    beta,
                    ViewMut::mat(&mut c),
                );
                assert!((&c - &expected).amax() < TOL, "NN {m}×{n}×{k}");
                // B given through its transpose (strided B).
                let mut c = c0.clone();
                gemm(
                    alpha,
                    View::mat(&a),
                    View::mat(&bt).t(),
                    beta,
                    ViewMut::mat(&mut c),
                );
                assert!((&c - &expected).amax() < TOL, "NT {m}×{n}×{k}");
                // Strided A takes the portable path.
                let at = a.transpose();
                let mut c = c0.clone();
                gemm(
                    alpha,
                    View::mat(&at).t(),
                    View::mat(&b),
                    beta,
                    ViewMut::mat(&mut c),
                );
                assert!((&c - &expected).amax() < TOL, "TN {m}×{n}×{k}");
                // The portable kernel directly (the CPU may pick the AVX2 one above).
                let mut c = c0.clone();
                // SAFETY: all three are whole, distinct matrices of matching sizes.
                unsafe {
                    gemm_generic(
                        m,
                        n,
                        k,
                        alpha,
                        a.as_ptr(),
                        1,
                        m,
                        b.as_ptr(),
                        1,
                        k,
                        beta,
                        c.as_mut_ptr(),
                        m,
                    );
                }
                assert!((&c - &expected).amax() < TOL, "generic {m}×{n}×{k}");
            }
        }
    }

    #[test]
    fn gemm_with_beta_zero_ignores_nan_in_c_and_writes_only_its_block() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let a = random(&mut rng, 6, 3);
        let b = random(&mut rng, 3, 5);
        let mut big = DMatrix::from_element(10, 9, f64::NAN);
        gemm(
            1.0,
            View::mat(&a),
            View::mat(&b),
            0.0,
            ViewMut::mat(&mut big).block(2, 3, 6, 5),
        );
        let expected = &a * &b;
        for j in 0..9 {
            for i in 0..10 {
                let inside = (2..8).contains(&i) && (3..8).contains(&j);
                if inside {
                    assert!((big[(i, j)] - expected[(i - 2, j - 3)]).abs() < TOL);
                } else {
                    assert!(big[(i, j)].is_nan(), "({i}, {j}) was written");
                }
            }
        }
    }

    #[test]
    fn gemm_rows_within_equals_the_product_of_copies() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let a = random(&mut rng, 5, 5);
        let mut m = random(&mut rng, 15, 11);
        let src = m.view((0, 2), (5, 7)).into_owned();
        let untouched = m.clone();
        gemm_rows_within(View::mat(&a), &mut m, 0, 10, 2, 7);
        assert!((m.view((10, 2), (5, 7)) - &a * &src).amax() < TOL);
        assert_eq!(m.rows(0, 10), untouched.rows(0, 10));
        assert_eq!(m.view((10, 0), (5, 2)), untouched.view((10, 0), (5, 2)));
        assert_eq!(m.view((10, 9), (5, 2)), untouched.view((10, 9), (5, 2)));
    }

    #[test]
    #[should_panic(expected = "overlap")]
    fn gemm_rows_within_rejects_overlapping_rows() {
        let a = DMatrix::identity(4, 4);
        let mut m = DMatrix::zeros(6, 2);
        gemm_rows_within(View::mat(&a), &mut m, 0, 2, 0, 2);
    }

    #[test]
    fn cholesky_matches_nalgebra_and_solves() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for n in [1, 2, 7, 15, 16, 17, 40, 140, 300] {
            let c = random(&mut rng, n, n);
            let h = &c * c.transpose() + DMatrix::identity(n, n) * 0.5;
            let mut l = h.clone();
            cholesky_in_place(&mut l, &mut CholeskyScratch::new(n)).expect("positive definite");
            let reference = nalgebra::Cholesky::new(h.clone()).expect("positive definite");
            let l_ref = reference.l();
            let scale = l_ref.amax();
            for j in 0..n {
                for i in j..n {
                    assert!(
                        (l[(i, j)] - l_ref[(i, j)]).abs() <= 1e-12 * scale,
                        "n = {n}, L[{i},{j}]"
                    );
                }
            }
            let b = random(&mut rng, n, 1);
            let mut x = b.clone();
            cholesky_solve(&l, x.as_mut_slice());
            // ‖H x − b‖ ≤ cond(H)·eps·‖b‖; cond ≤ ~1e4 for these matrices.
            assert!((&h * &x - &b).amax() < 1e-10, "n = {n}");
            let mut xs = DMatrix::from_columns(&[b.column(0), b.column(0)]);
            cholesky_solve_neg_columns(&l, &mut xs);
            assert!((xs.column(1) + &x).amax() < 1e-14);
        }
    }

    #[test]
    fn portable_paths_match_the_fast_ones() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let n = 45;
        let c = random(&mut rng, n, n);
        let h = &c * c.transpose() + DMatrix::identity(n, n);
        let (a, b) = (random(&mut rng, 14, 30), random(&mut rng, 30, 9));
        let mut scratch = CholeskyScratch::new(n);
        let mut run = || {
            let mut l = h.clone();
            cholesky_in_place(&mut l, &mut scratch).expect("positive definite");
            let mut x = DVector::from_fn(n, |i, _| (i as f64).sin());
            cholesky_solve(&l, x.as_mut_slice());
            let mut xr = DMatrix::from_fn(n, 4, |i, j| ((i + j) as f64).cos());
            cholesky_solve_neg_columns(&l, &mut xr);
            let mut prod = DMatrix::zeros(14, 9);
            gemm(
                1.0,
                View::mat(&a),
                View::mat(&b),
                0.0,
                ViewMut::mat(&mut prod),
            );
            (l, x, xr, prod)
        };
        #[cfg(target_arch = "x86_64")]
        assert!(
            !with_portable_kernels(has_avx2_fma),
            "the switch takes effect"
        );
        #[cfg(target_arch = "x86_64")]
        if !has_avx2_fma() {
            eprintln!("this CPU lacks AVX2/FMA: both runs take the portable path");
        }
        let fast = run();
        let portable = with_portable_kernels(&mut run);
        // FMA vs separate multiply-add: roundoff differences only (measured 3.3e-15,
        // 1.4e-15, 1.4e-15, 1.3e-15 on entries up to 6.7, 0.77, 0.83, 5.8).
        assert!((&fast.0 - &portable.0).amax() < 1e-14);
        assert!((&fast.1 - &portable.1).amax() < 4.2e-15);
        assert!((&fast.2 - &portable.2).amax() < 4.3e-15);
        assert!((&fast.3 - &portable.3).amax() < 4e-15);
    }

    #[test]
    fn cholesky_reports_the_first_bad_pivot() {
        let mut scratch = CholeskyScratch::new(3);
        let mut m = DMatrix::from_row_slice(3, 3, &[4.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        assert_eq!(
            cholesky_in_place(&mut m, &mut scratch),
            Err(NotPositiveDefinite { pivot: 1 })
        );
        let mut m = DMatrix::from_row_slice(2, 2, &[f64::NAN, 0.0, 0.0, 1.0]);
        assert_eq!(
            cholesky_in_place(&mut m, &mut scratch),
            Err(NotPositiveDefinite { pivot: 0 })
        );
        // An infinite pivot is no factorization either, even where the next one is fine.
        let mut m = DMatrix::from_row_slice(
            3,
            3,
            &[1.0, 0.0, 0.0, 0.0, f64::INFINITY, 0.0, 0.0, 0.0, 1.0],
        );
        assert_eq!(
            cholesky_in_place(&mut m, &mut scratch),
            Err(NotPositiveDefinite { pivot: 1 })
        );
        // Beyond the unrolled sizes the inverse runs the same checks.
        let mut big = DMatrix::<f64>::identity(9, 9);
        big[(4, 4)] = -1.0;
        let mut out = DMatrix::zeros(9, 9);
        assert_eq!(
            spd_inverse_into(1.0, &mut big, &mut CholeskyScratch::new(9), &mut out),
            Err(NotPositiveDefinite { pivot: 4 })
        );
    }

    #[test]
    fn block_lower_gemv_t_skips_only_zero_blocks() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (nx, nu, n) = (3, 2, 4);
        let mut m = random(&mut rng, n * nx, n * nu);
        for j in 0..n {
            m.view_mut((0, j * nu), (j * nx, nu)).fill(0.0);
        }
        let x = random(&mut rng, n * nx, 1);
        let mut y = random(&mut rng, n * nu, 1);
        let expected = m.transpose() * &x + &y;
        gemv_t_block_lower(&m, nx, nu, x.as_slice(), y.as_mut_slice());
        assert!((y - expected).amax() < TOL);
    }

    #[test]
    fn transpose_and_mirror() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let a = random(&mut rng, 3, 5);
        let mut t = DMatrix::zeros(5, 3);
        transpose(View::mat(&a), ViewMut::mat(&mut t));
        assert_eq!(t, a.transpose());
        // Both paths: up to 32 (unchecked columns) and past it (tiles).
        for n in [1, 4, 14, 32, 33, 50] {
            let s0 = random(&mut rng, n, n);
            let mut s = s0.clone();
            mirror_lower(&mut s);
            assert_eq!(s, s.transpose(), "n = {n}");
            assert_eq!(s.lower_triangle(), s0.lower_triangle(), "n = {n}");
        }
    }

    #[test]
    fn gemm_lower_writes_the_lower_triangle_of_the_product_and_no_more() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for &(n, k) in &[(1, 1), (7, 3), (8, 14), (14, 14), (14, 7), (17, 5)] {
            let (a, b) = (random(&mut rng, n, k), random(&mut rng, k, n));
            let c0 = random(&mut rng, n, n);
            let mut c = c0.clone();
            gemm_lower(-0.5, View::mat(&a), View::mat(&b), 2.0, &mut c);
            // The full product by the same kernel sums each entry in the same order, so
            // the lower triangle must match it exactly (the kernel itself is checked
            // against nalgebra in `gemm_matches_nalgebra_for_every_tile_shape_and_stride`).
            let mut want = c0.clone();
            gemm(
                -0.5,
                View::mat(&a),
                View::mat(&b),
                2.0,
                ViewMut::mat(&mut want),
            );
            for j in 0..n {
                for i in 0..n {
                    let panel = j / LOWER_PANEL * LOWER_PANEL;
                    if i >= j {
                        assert_eq!(c[(i, j)], want[(i, j)], "n={n} ({i},{j})");
                    } else if i < panel {
                        // Above the diagonal block of its panel: untouched.
                        assert_eq!(c[(i, j)], c0[(i, j)], "n={n} ({i},{j})");
                    }
                }
            }
        }
    }

    /// The unrolled `−S⁻¹` of the input sizes of arms (the Riccati recursion's `α = −1`)
    /// against the general (faer) code: the Cholesky factor and `−S⁻¹` to roundoff (the
    /// sums run in another order), exactly symmetric, and the same refusals.
    #[test]
    fn fixed_size_inverse_matches_the_general_one() {
        for n in 1..=8 {
            let x = DMatrix::from_fn(n, n, |i, j| ((3 * i + 5 * j + n) as f64).sin());
            let spd = &x * x.transpose() + DMatrix::identity(n, n) * 0.05;
            let (mut s_general, mut s_fixed) = (spd.clone(), spd.clone());
            let mut scratch = CholeskyScratch::new(n);
            let (mut inv_general, mut inv_fixed) = (DMatrix::zeros(n, n), DMatrix::zeros(n, n));
            spd_inverse_general(-1.0, &mut s_general, &mut scratch, &mut inv_general).unwrap();
            spd_inverse_into(-1.0, &mut s_fixed, &mut scratch, &mut inv_fixed).unwrap();
            // Backward-stable factors of one matrix: within a few n·u of max |L|.
            let l_scale = s_general.lower_triangle().amax();
            assert!(
                (s_fixed.lower_triangle() - s_general.lower_triangle()).amax()
                    <= 4.0 * n as f64 * f64::EPSILON * l_scale,
                "n = {n}"
            );
            assert_eq!(inv_fixed, inv_fixed.transpose(), "n = {n}");
            assert_eq!(inv_general, inv_general.transpose(), "n = {n}");
            // Two backward-stable inverses of one matrix (faer inverts L by its own blocked
            // substitution): each within n·u·cond(S) of S⁻¹, relative to max |S⁻¹| (measured
            // ≤ 7.3e-15 at cond 632, against a bound of 1.1e-12).
            let (n_f, u) = (n as f64, f64::EPSILON);
            let eig = spd.clone().symmetric_eigen().eigenvalues;
            let cond = eig.max() / eig.min();
            let scale = inv_general.amax();
            let apart = (&inv_fixed - &inv_general).amax() / scale;
            assert!(apart <= n_f * u * cond, "n = {n}: {apart:e}");
            // Backward stable: ‖S·S⁻¹ − I‖ ≲ n·u·cond(S) (cond ≤ 632 here; measured ≤ 3.7e-14).
            assert!(
                (&spd * &inv_fixed + DMatrix::identity(n, n)).amax() <= n_f * u * cond,
                "n = {n}"
            );

            let mut indefinite = spd.clone();
            indefinite[(n - 1, n - 1)] = -1.0;
            let mut general = indefinite.clone();
            assert_eq!(
                spd_inverse_general(-1.0, &mut general, &mut scratch, &mut inv_general),
                Err(NotPositiveDefinite { pivot: n - 1 })
            );
            assert_eq!(
                spd_inverse_into(-1.0, &mut indefinite, &mut scratch, &mut inv_fixed),
                Err(NotPositiveDefinite { pivot: n - 1 })
            );
            let mut nan = spd.clone();
            nan[(0, 0)] = f64::NAN;
            assert_eq!(
                spd_inverse_into(-1.0, &mut nan, &mut scratch, &mut inv_fixed),
                Err(NotPositiveDefinite { pivot: 0 })
            );
            let mut general_nan = spd.clone();
            general_nan[(0, 0)] = f64::NAN;
            assert_eq!(
                spd_inverse_general(-1.0, &mut general_nan, &mut scratch, &mut inv_general),
                Err(NotPositiveDefinite { pivot: 0 })
            );
        }
    }
}

mod square {
    use crate::*;
    use nalgebra::DMatrix;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(n: usize, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
        DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0))
    }

    #[test]
    fn matmul_matches_nalgebra_for_all_tile_remainders() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for n in 1..=13 {
            let a = random(n, &mut rng);
            let b = random(n, &mut rng);
            let c0 = random(n, &mut rng);
            let want = &a * &b;
            let mut c = c0.clone();
            matmul(n, a.as_slice(), b.as_slice(), c.as_mut_slice(), false);
            // Same products, different summation order: a few ulps of n·max|a||b|.
            assert!((&c - &want).amax() < 1e-14 * n as f64, "n = {n}");
            let mut c = c0.clone();
            matmul(n, a.as_slice(), b.as_slice(), c.as_mut_slice(), true);
            assert!((&c - (&want + &c0)).amax() < 1e-14 * n as f64, "n = {n}");
        }
    }

    #[test]
    fn matvec_and_norm1_match_nalgebra() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let n = 7;
        let a = random(n, &mut rng);
        let x = nalgebra::DVector::from_fn(n, |_, _| rng.random_range(-1.0..1.0));
        let mut y = vec![0.0; n];
        matvec(n, a.as_slice(), x.as_slice(), &mut y);
        let want = &a * &x;
        for (yi, wi) in y.iter().zip(want.iter()) {
            assert!((yi - wi).abs() < 1e-15 * n as f64);
        }
        let want_norm = a.column_iter().map(|c| c.abs().sum()).fold(0.0, f64::max);
        assert_eq!(norm1(n, a.as_slice()), want_norm);
    }

    #[test]
    fn transposed_matvec_matches_nalgebra_with_and_without_zero_rows() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for n in 1..=13 {
            for r in [n, n / 2] {
                let mut a = random(n, &mut rng);
                a.rows_mut(r, n - r).fill(0.0);
                let x = nalgebra::DVector::from_fn(n, |_, _| rng.random_range(-1.0..1.0));
                let mut y = vec![f64::NAN; n];
                matvec_t_rows(n, r, a.as_slice(), x.as_slice(), &mut y);
                let want = a.transpose() * &x;
                for (yi, wi) in y.iter().zip(want.iter()) {
                    // Same products, possibly another summation order: ≤ n·u of Σ|a||x| ≤ n.
                    assert!(
                        (yi - wi).abs() < n as f64 * f64::EPSILON,
                        "n = {n}, r = {r}"
                    );
                }
            }
        }
    }

    #[test]
    fn lu_solve_matches_nalgebra_and_needs_pivoting() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for n in 1..=9 {
            let mut a = random(n, &mut rng);
            // A zero leading entry forces a row exchange.
            a[(0, 0)] = 0.0;
            let b = random(n, &mut rng);
            let mut lu = a.clone();
            let mut x = b.clone();
            if n == 1 {
                assert_eq!(
                    lu_solve_in_place(n, lu.as_mut_slice(), x.as_mut_slice()),
                    Err(Singular { column: 0 })
                );
                continue;
            }
            lu_solve_in_place(n, lu.as_mut_slice(), x.as_mut_slice()).expect("pivoting solves it");
            let residual = (&a * &x - &b).amax();
            // Backward stable solve: residual ~ eps·‖A‖·‖X‖ with modest random matrices.
            assert!(residual < 1e-12, "n = {n}, residual {residual}");
        }
    }

    #[test]
    fn lu_reports_singular_matrix() {
        let n = 3;
        let mut lu = DMatrix::from_row_slice(3, 3, &[1.0, 2.0, 3.0, 2.0, 4.0, 6.0, 0.0, 0.0, 0.0]);
        let mut rhs = DMatrix::<f64>::identity(3, 3);
        // Row 2 is twice row 1: after the first elimination column 1 has no pivot left.
        assert_eq!(
            lu_solve_in_place(n, lu.as_mut_slice(), rhs.as_mut_slice()),
            Err(Singular { column: 1 })
        );
    }
}
