//! The AVX2 + FMA register-tiled kernel of [`super::gemm_ptr`].

use core::arch::x86_64::*;

/// Register tile: 8 rows (two 4-wide vectors) × 4 columns of C, all of k per tile.
const MR: usize = 8;
const NR: usize = 4;
/// Depth of one pass: an 8 × 256 tile of A is 16 KiB.
const KC: usize = 256;

/// `C ← β C + α A B` with unit row stride in `A`.
///
/// # Safety
/// AVX2 + FMA available; pointers as in `gemm_ptr`.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn gemm(
    m: usize,
    n: usize,
    k: usize,
    alpha: f64,
    a: *const f64,
    lda: usize,
    b: *const f64,
    brs: usize,
    bcs: usize,
    beta: f64,
    c: *mut f64,
    ldc: usize,
) {
    // k in chunks of KC so that one A tile (8 × KC) stays in L1 while it meets every
    // column group of B; row tiles outer, column groups inner.
    let mut p0 = 0;
    loop {
        let kc = (k - p0).min(KC);
        let beta = if p0 == 0 { beta } else { 1.0 };
        let (a, b) = (a.add(p0 * lda), b.add(p0 * brs));
        let mut i = 0;
        while i < m {
            let mr = (m - i).min(MR);
            let mut j = 0;
            while j < n {
                let nr = (n - j).min(NR);
                // SAFETY: tile (i, j) of this k chunk lies inside the caller's blocks.
                unsafe {
                    let (ai, bj, cij) = (a.add(i), b.add(j * bcs), c.add(i + j * ldc));
                    macro_rules! go {
                        ($nr:literal) => {
                            match mr {
                                8 => tile::<$nr, 2, true>(
                                    mr, kc, alpha, ai, lda, bj, brs, bcs, beta, cij, ldc,
                                ),
                                5..=7 => tile::<$nr, 2, false>(
                                    mr, kc, alpha, ai, lda, bj, brs, bcs, beta, cij, ldc,
                                ),
                                4 => tile::<$nr, 1, true>(
                                    mr, kc, alpha, ai, lda, bj, brs, bcs, beta, cij, ldc,
                                ),
                                _ => tile::<$nr, 1, false>(
                                    mr, kc, alpha, ai, lda, bj, brs, bcs, beta, cij, ldc,
                                ),
                            }
                        };
                    }
                    match nr {
                        4 => go!(4),
                        3 => go!(3),
                        2 => go!(2),
                        _ => go!(1),
                    }
                }
                j += NR;
            }
            i += MR;
        }
        p0 += kc;
        if p0 >= k {
            break;
        }
    }
}

/// Lane mask with the first `n` (1..=4) lanes on.
///
/// # Safety
/// AVX available (inlined into `gemm`).
#[inline(always)]
unsafe fn lane_mask(n: usize) -> __m256i {
    let on = |l: usize| if l < n { -1_i64 } else { 0 };
    // SAFETY: the caller runs with AVX enabled.
    unsafe { _mm256_setr_epi64x(on(0), on(1), on(2), on(3)) }
}

/// One `mr × NC` tile (`V` vectors of 4 rows; `FULL`: the last vector has 4 rows).
///
/// # Safety
/// As `gemm`; rows beyond `mr` are neither read (masked loads) nor written.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn tile<const NC: usize, const V: usize, const FULL: bool>(
    mr: usize,
    k: usize,
    alpha: f64,
    a: *const f64,
    lda: usize,
    b: *const f64,
    brs: usize,
    bcs: usize,
    beta: f64,
    c: *mut f64,
    ldc: usize,
) {
    let last = mr - 4 * (V - 1);
    // SAFETY: inlined into `gemm`, which runs with AVX2 + FMA enabled.
    let (mask, mut acc) = unsafe { (lane_mask(last), [[_mm256_setzero_pd(); V]; NC]) };
    // SAFETY: the loads address column p of the A tile (masked past `mr`) and
    // entries (p, q) of the B tile, all inside the caller's blocks.
    unsafe {
        for p in 0..k {
            let ap = a.add(p * lda);
            let mut av = [_mm256_setzero_pd(); V];
            for (v, slot) in av.iter_mut().enumerate() {
                *slot = if v + 1 < V || FULL {
                    _mm256_loadu_pd(ap.add(4 * v))
                } else {
                    _mm256_maskload_pd(ap.add(4 * v), mask)
                };
            }
            let bp = b.add(p * brs);
            for (q, accq) in acc.iter_mut().enumerate() {
                let bq = _mm256_broadcast_sd(&*bp.add(q * bcs));
                for v in 0..V {
                    accq[v] = _mm256_fmadd_pd(av[v], bq, accq[v]);
                }
            }
        }
        let va = _mm256_set1_pd(alpha);
        let vb = _mm256_set1_pd(beta);
        for (q, accq) in acc.iter().enumerate() {
            let cq = c.add(q * ldc);
            for (v, accv) in accq.iter().enumerate() {
                let lanes = if v + 1 < V || FULL { 4 } else { last };
                let p = cq.add(4 * v);
                let mut r = _mm256_mul_pd(va, *accv);
                if beta != 0.0 {
                    let old = if lanes == 4 {
                        _mm256_loadu_pd(p)
                    } else {
                        _mm256_maskload_pd(p, mask)
                    };
                    r = _mm256_fmadd_pd(vb, old, r);
                }
                // Partial vectors by 128- and 64-bit stores: masked stores are
                // slow on some CPUs, and a lane loop compiles to a `memcpy` call.
                let low = _mm256_castpd256_pd128(r);
                match lanes {
                    4 => _mm256_storeu_pd(p, r),
                    3 => {
                        _mm_storeu_pd(p, low);
                        _mm_storel_pd(p.add(2), _mm256_extractf128_pd::<1>(r));
                    }
                    2 => _mm_storeu_pd(p, low),
                    _ => _mm_storel_pd(p, low),
                }
            }
        }
    }
}
