//! Products on column buffers padded to whole 4-wide vectors (leading dimension `ld`, rows
//! past the data zero): the power recurrence of a mechanical system's matrix exponential.
//! No FMA, as in [`crate::matmul_rows`]: both builds give the same bits.

crate::multiversion! {
    avx2 =>
    /// `Z = A₁ Z₁ + A₂ Z₂`, column by column (`z1`, `z2`, `z`: `ld × w`; `a1`, `a2`:
    /// `ld × k`; only the first `k` rows of `Z₁`, `Z₂` are read): each column sums the `A₁`
    /// terms, then the `A₂` terms, in order of `p`, from zero. For `ld = 4, 8, 12, 16` the
    /// column's sums stay in registers (same operations, same order, same bits).
    #[allow(clippy::too_many_arguments)]
    pub fn two_products_padded(
        k: usize,
        ld: usize,
        w: usize,
        a1: &[f64],
        a2: &[f64],
        z1: &[f64],
        z2: &[f64],
        z: &mut [f64],
    ) {
        macro_rules! fixed {
            ($($c:literal)*) => {
                match ld / 4 {
                    $($c => return two_products_fixed::<$c>(k, w, a1, a2, z1, z2, z),)*
                    _ => {}
                }
            };
        }
        fixed!(1 2 3 4);
        for j in 0..w {
            let out = &mut z[j * ld..(j + 1) * ld];
            out.fill(0.0);
            for (m, zi) in [(a1, z1), (a2, z2)] {
                for p in 0..k {
                    let s = zi[p + j * ld];
                    for (o, x) in out.iter_mut().zip(&m[p * ld..(p + 1) * ld]) {
                        *o += x * s;
                    }
                }
            }
        }
    }
}

/// [`two_products_padded`] with `ld = 4·C`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn two_products_fixed<const C: usize>(
    k: usize,
    w: usize,
    a1: &[f64],
    a2: &[f64],
    z1: &[f64],
    z2: &[f64],
    z: &mut [f64],
) {
    let ld = 4 * C;
    for j in 0..w {
        let mut acc = [[0.0f64; 4]; C];
        for (m, zi) in [(a1, z1), (a2, z2)] {
            for (p, s) in zi[j * ld..j * ld + k].iter().enumerate() {
                let m_col = &m[p * ld..(p + 1) * ld];
                for c in 0..C {
                    for l in 0..4 {
                        acc[c][l] += m_col[4 * c + l] * s;
                    }
                }
            }
        }
        let out = &mut z[j * ld..(j + 1) * ld];
        for c in 0..C {
            out[4 * c..4 * c + 4].copy_from_slice(&acc[c]);
        }
    }
}
