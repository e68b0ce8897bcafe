//! Bad sizes and bad numbers at every public entry point come back as typed errors: no
//! panic, no abort, no allocation sized by the bad value.

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, RngSeed};
use recede_zoh::nalgebra::{dmatrix, dvector, DMatrix, DVector};
use recede_zoh::{
    discretize, discretize_affine, expm, Discretize, Expm, SecondOrderZoh, Stage, Zoh, ZohError,
    MAX_DIMENSION,
};

fn too_large(what: &'static str, value: usize) -> ZohError {
    ZohError::TooLarge {
        what,
        value,
        max: MAX_DIMENSION,
    }
}

/// Sizes whose buffers overflow `usize` (or exceed the limit) are refused before allocating:
/// were they not, `n·n` would overflow or the allocation abort the test process.
#[test]
fn overflowing_sizes_are_too_large_for_every_constructor() {
    assert_eq!(
        Zoh::new(usize::MAX, 1).unwrap_err(),
        too_large("nx + nu + 1", usize::MAX)
    );
    assert_eq!(
        Zoh::new(1, usize::MAX).unwrap_err(),
        too_large("nx + nu + 1", usize::MAX)
    );
    // Just above the limit: the value is the augmented size itself.
    assert_eq!(
        Zoh::new(MAX_DIMENSION - 1, 1).unwrap_err(),
        too_large("nx + nu + 1", MAX_DIMENSION + 1)
    );
    assert_eq!(
        SecondOrderZoh::new(usize::MAX / 2 + 1, 0).unwrap_err(),
        too_large("2·nv + nu + 1", usize::MAX)
    );
    assert_eq!(
        SecondOrderZoh::new(MAX_DIMENSION / 2, 0).unwrap_err(),
        too_large("2·nv + nu + 1", MAX_DIMENSION + 1)
    );
    assert_eq!(
        Expm::new(usize::MAX).unwrap_err(),
        too_large("n", usize::MAX)
    );
    assert_eq!(
        Expm::new(MAX_DIMENSION + 1).unwrap_err(),
        too_large("n", MAX_DIMENSION + 1)
    );
    assert_eq!(
        Stage::zeros(usize::MAX, usize::MAX).unwrap_err(),
        too_large("nx + nu + 1", usize::MAX)
    );
    let msg = Zoh::new(usize::MAX, 1).unwrap_err().to_string();
    assert!(
        msg.contains("MAX_DIMENSION") && msg.contains("smaller model"),
        "{msg}"
    );
}

/// NaN or ±inf in `Ac`, `Bc`, `c` or the matrix of [`expm`] is located; so is a bad `Ts`.
#[test]
fn non_finite_inputs_are_typed_errors() {
    let ac = dmatrix![0.0, 1.0; -4.0, -0.5];
    let bc = dmatrix![0.0; 2.0];
    let c = dvector![0.0, 0.1];
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut a = ac.clone();
        a[(1, 0)] = bad;
        assert_eq!(
            discretize(&a, &bc, 0.01).unwrap_err(),
            ZohError::NonFinite {
                what: "ac",
                row: 1,
                col: 0
            }
        );
        let mut b = bc.clone();
        b[(1, 0)] = bad;
        assert_eq!(
            discretize(&ac, &b, 0.01).unwrap_err(),
            ZohError::NonFinite {
                what: "bc",
                row: 1,
                col: 0
            }
        );
        let mut d = c.clone();
        d[1] = bad;
        assert_eq!(
            discretize_affine(&ac, &bc, &d, 0.01).unwrap_err(),
            ZohError::NonFinite {
                what: "c",
                row: 1,
                col: 0
            }
        );
        assert_eq!(
            expm(&a).unwrap_err(),
            ZohError::NonFinite {
                what: "m",
                row: 1,
                col: 0
            }
        );
        let mut second = SecondOrderZoh::new(1, 1).expect("small size");
        let (mut a_out, mut b_out) = (DMatrix::zeros(2, 2), DMatrix::zeros(2, 1));
        assert_eq!(
            second
                .discretize_into(&a, &bc, 0.01, &mut a_out, &mut b_out)
                .unwrap_err(),
            ZohError::NonFinite {
                what: "ac",
                row: 1,
                col: 0
            }
        );
    }
    for ts in [0.0, -0.01, f64::NEG_INFINITY, f64::INFINITY, -1e300] {
        assert_eq!(
            discretize(&ac, &bc, ts).unwrap_err(),
            ZohError::InvalidSampleTime { ts }
        );
    }
    assert!(matches!(
        discretize(&ac, &bc, f64::NAN).unwrap_err(),
        ZohError::InvalidSampleTime { ts } if ts.is_nan()
    ));
    // A huge value prints as typed, not as 301 digits.
    let msg = discretize(&ac, &bc, -1e300).unwrap_err().to_string();
    assert!(
        msg.contains("-1e300") && !msg.contains("0000000000"),
        "{msg}"
    );
}

/// Entries of 1e300 (and products that overflow) end in [`ZohError::Overflow`] at once:
/// no endless squaring, no silent NaN.
#[test]
fn huge_entries_overflow_to_an_error() {
    let huge = DMatrix::from_element(4, 4, 1e300);
    assert!(matches!(
        expm(&huge).unwrap_err(),
        ZohError::Overflow { norm_ts } if norm_ts > 1e300
    ));
    let ac = dmatrix![0.0, 1.0; 0.0, 0.0];
    let bc = dmatrix![0.0; 1.0];
    // Ts·Ac overflows when formed: the norm reported is +inf.
    assert_eq!(
        discretize(&(&ac * 1e300), &bc, 1e300).unwrap_err(),
        ZohError::Overflow {
            norm_ts: f64::INFINITY
        }
    );
    // Ts = f64::MAX: M·Ts is finite, its norm far beyond what squaring can reach.
    assert_eq!(
        discretize(&ac, &bc, f64::MAX).unwrap_err(),
        ZohError::Overflow { norm_ts: f64::MAX }
    );
    let msg = expm(&huge).unwrap_err().to_string();
    assert!(msg.contains("e300") && !msg.contains("0000000000"), "{msg}");
}

/// Shapes that disagree name the argument and both shapes.
#[test]
fn mismatched_dimensions_name_the_argument() {
    let ac = dmatrix![0.0, 1.0; -4.0, -0.5];
    let bc = dmatrix![0.0; 2.0];
    assert_eq!(
        discretize(&DMatrix::zeros(2, 3), &bc, 0.01).unwrap_err(),
        ZohError::NotSquare {
            what: "ac",
            rows: 2,
            cols: 3
        }
    );
    assert_eq!(
        discretize(&ac, &DMatrix::zeros(3, 1), 0.01).unwrap_err(),
        ZohError::DimensionMismatch {
            what: "bc",
            expected: (2, 1),
            got: (3, 1)
        }
    );
    assert_eq!(
        discretize_affine(&ac, &bc, &DVector::zeros(3), 0.01).unwrap_err(),
        ZohError::DimensionMismatch {
            what: "c",
            expected: (2, 1),
            got: (3, 1)
        }
    );
    let mut zoh = Zoh::new(2, 1).expect("small size");
    let mut b_out = DMatrix::zeros(2, 1);
    assert_eq!(
        zoh.discretize_into(&ac, &bc, 0.01, &mut DMatrix::zeros(3, 3), &mut b_out)
            .unwrap_err(),
        ZohError::DimensionMismatch {
            what: "a (output)",
            expected: (2, 2),
            got: (3, 3)
        }
    );
    let mut w = Expm::new(2).expect("small size");
    assert_eq!(
        w.expm_into(&DMatrix::zeros(3, 3), &mut DMatrix::zeros(2, 2))
            .unwrap_err(),
        ZohError::DimensionMismatch {
            what: "m",
            expected: (2, 2),
            got: (3, 3)
        }
    );
    assert!(matches!(
        Stage::new(DMatrix::zeros(2, 3), bc.clone(), DVector::zeros(2)).unwrap_err(),
        ZohError::NotSquare { what: "A", .. }
    ));
    assert!(matches!(
        expm(&DMatrix::zeros(2, 3)).unwrap_err(),
        ZohError::NotSquare { what: "m", .. }
    ));
}

/// Values that break things: NaN, ±inf, ±1e300, a subnormal and zero.
fn bad_value() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(0.0),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(1e300),
        Just(-1e300),
        Just(1e-310),
    ]
}

/// Moderate entries (some large) with up to two bad values at random places: a third of
/// the cases clean, the others hostile in one or two entries.
fn entries(len: usize) -> impl Strategy<Value = Vec<f64>> {
    (
        proptest::collection::vec(prop_oneof![4 => -3.0f64..3.0, 1 => -1e6f64..1e6], len),
        proptest::collection::vec((0..len, bad_value()), 0..3),
    )
        .prop_map(|(mut values, bad)| {
            for (i, v) in bad {
                values[i] = v;
            }
            values
        })
}

fn sample_time() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => 1e-4f64..0.1,
        1 => Just(0.0),
        1 => Just(-0.01),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(1e300),
        1 => Just(1e-300),
        1 => 0.1f64..100.0,
    ]
}

fn seeded(cases: u32) -> Config {
    Config {
        cases,
        rng_algorithm: RngAlgorithm::ChaCha,
        rng_seed: RngSeed::Fixed(0x05ee_d2e0),
        failure_persistence: None,
        ..Config::default()
    }
}

/// What every successful call must return: finite numbers only.
fn all_finite(m: &[f64]) -> bool {
    m.iter().all(|x| x.is_finite())
}

proptest! {
    #![proptest_config(seeded(2000))]

    /// Random small sizes (shapes that may disagree by one) and random entries: every public
    /// constructor and call returns `Ok` with finite output or a typed `Err`, never panics.
    #[test]
    fn no_public_call_panics(
        nv in 0usize..3,
        nu in 0usize..3,
        extra_row in 0usize..2,
        values in entries(64),
        ts in sample_time(),
        affine in any::<bool>(),
    ) {
        let nx = 2 * nv;
        let mut next = values.iter().copied().cycle();
        let mut fill = |r: usize, c: usize| DMatrix::from_fn(r, c, |_, _| next.next().unwrap_or(0.0));
        let ac = fill(nx, nx);
        let bc = fill(nx + extra_row, nu);
        let c = DVector::from_column_slice(fill(nx, 1).as_slice());

        let checked = |r: Result<Stage, ZohError>| {
            if let Ok(stage) = r {
                assert!(all_finite(stage.a.as_slice()) && all_finite(stage.b.as_slice())
                    && all_finite(stage.d.as_slice()));
            }
        };
        checked(discretize(&ac, &bc, ts));
        checked(discretize_affine(&ac, &bc, &c, ts));
        if let Ok(e) = expm(&(&ac * ts.min(1e3))) {
            prop_assert!(all_finite(e.as_slice()));
        }
        let _ = Stage::new(ac.clone(), bc.clone(), c.clone());
        let _ = Stage::linear(ac.clone(), bc.clone());

        let mut out = Stage::zeros(nx, nu).expect("small size");
        let mut zoh = Zoh::new(nx, nu).expect("small size");
        let mut second = SecondOrderZoh::new(nv, nu).expect("small size");
        for w in [&mut zoh as &mut dyn Discretize, &mut second] {
            let r = if affine {
                w.discretize_stage_into(&ac, &bc, &c, ts, &mut out)
            } else {
                w.discretize_into(&ac, &bc, ts, &mut out.a, &mut out.b)
            };
            if r.is_ok() {
                prop_assert!(all_finite(out.a.as_slice()) && all_finite(out.b.as_slice())
                    && all_finite(out.d.as_slice()));
            }
        }
        let mut w = Expm::new(nx).expect("small size");
        let mut e = DMatrix::zeros(nx, nx);
        if w.expm_into(&ac, &mut e).is_ok() {
            prop_assert!(all_finite(e.as_slice()));
        }
    }
}
