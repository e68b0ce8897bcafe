//! Size limits, checked before anything is allocated.
//!
//! Every constructor that allocates from a horizon, a dimension or a step count first
//! checks the horizon against [`MAX_HORIZON`] and then adds up, with saturating `u64`
//! arithmetic, the bytes of the buffers it is about to allocate; more than
//! [`MAX_WORKSPACE_BYTES`] is [`MpcError::TooMuchMemory`] with the figure, before the first
//! allocation. The estimates count the dense buffers recede allocates (Clarabel's
//! factorization, where it runs, comes on top), so a refused problem would need at least
//! what the error says.

use std::fmt;
use std::mem::size_of;

use nalgebra::{DMatrix, DVector};

use crate::MpcError;

/// Largest horizon `N` of any problem, reference window or fallback plan: 100 s of preview
/// at 1 kHz. Memory, not this limit, is what binds the condensed problem (its `H` alone is
/// `(N·nu)²` numbers: `N < 1 000` at arm sizes, see [`MAX_WORKSPACE_BYTES`]); the Riccati
/// recursion and the sparse QP grow as `O(N)` and reach it. `recede-track` caps its
/// configurations lower (`MAX_HORIZON = 2 000`).
pub const MAX_HORIZON: usize = 100_000;

/// Memory budget of one problem's buffers (4 GiB), or of one recorded closed loop.
///
/// At `nx = 14`, `nu = 7` (a 7-DOF arm) the condensed problem, `(N·nx)² + 3·(N·nu)² +
/// 2·N²·nx·nu` numbers (plus copies of `H`, `B_bar` and Clarabel's `P` in the constrained
/// form), passes this budget above `N = 997` alone and `N = 826` constrained; the Riccati
/// recursion, about 7 kB per stage there, and the sparse QP stay within it up to
/// [`MAX_HORIZON`].
pub const MAX_WORKSPACE_BYTES: u64 = 4 << 30;

/// The effective budget: [`MAX_WORKSPACE_BYTES`], or less where `usize` cannot address it.
pub(crate) fn budget() -> u64 {
    MAX_WORKSPACE_BYTES.min(isize::MAX as u64)
}

/// `0 < horizon ≤ MAX_HORIZON`.
pub(crate) fn check_horizon(horizon: usize) -> Result<(), MpcError> {
    if horizon == 0 {
        return Err(MpcError::ZeroHorizon);
    }
    if horizon > MAX_HORIZON {
        return Err(MpcError::TooLarge {
            what: "horizon N",
            value: horizon,
            max: MAX_HORIZON,
            hint: "use a shorter horizon (recede_mpc::MAX_HORIZON)",
        });
    }
    Ok(())
}

/// A byte count that saturates at `u64::MAX` instead of overflowing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) struct Bytes(pub(crate) u64);

impl Bytes {
    /// `count` numbers of `f64`, `count` the product of `factors`.
    pub(crate) fn f64s(factors: &[usize]) -> Self {
        Self(product(factors).saturating_mul(size_of::<f64>() as u64))
    }

    /// `count` matrix (or vector) headers: the allocations of a `Vec<DMatrix>`.
    pub(crate) fn headers(count: usize) -> Self {
        let header = size_of::<DMatrix<f64>>().max(size_of::<DVector<f64>>());
        Self((count as u64).saturating_mul(header as u64))
    }

    /// `self · k`.
    pub(crate) fn times(self, k: usize) -> Self {
        Self(self.0.saturating_mul(k as u64))
    }

    /// `Err(TooMuchMemory)` above the budget.
    pub(crate) fn check(
        self,
        what: &'static str,
        (nx, nu, horizon): (usize, usize, usize),
        hint: &'static str,
    ) -> Result<(), MpcError> {
        let max = budget();
        if self.0 > max {
            return Err(MpcError::TooMuchMemory {
                what,
                nx,
                nu,
                horizon,
                bytes: self.0,
                max,
                hint,
            });
        }
        Ok(())
    }
}

impl std::ops::Add for Bytes {
    type Output = Self;
    fn add(self, other: Self) -> Self {
        Self(self.0.saturating_add(other.0))
    }
}

impl std::iter::Sum for Bytes {
    fn sum<I: Iterator<Item = Self>>(iter: I) -> Self {
        iter.fold(Self(0), |a, b| a + b)
    }
}

/// The product of `factors` in `u64`, saturating.
fn product(factors: &[usize]) -> u64 {
    factors
        .iter()
        .fold(1u64, |acc, &f| acc.saturating_mul(f as u64))
}

/// `a + b + …` in `usize`, saturating (a saturated size fails every budget).
pub(crate) fn sum(terms: &[usize]) -> usize {
    terms.iter().fold(0usize, |acc, &t| acc.saturating_add(t))
}

/// The buffers of [`Prediction`](crate::Prediction) for `(nx, nu, N)`: `A_bar`, `B_bar`,
/// `d_bar`, and the first block column the LTI build forms.
pub(crate) fn prediction_bytes(nx: usize, nu: usize, n: usize) -> Bytes {
    Bytes::f64s(&[n, nx, nx])
        + Bytes::f64s(&[n, nx, n, nu])
        + Bytes::f64s(&[n, nx])
        + Bytes::f64s(&[n, nx, nu])
}

/// The condensed problem's dense matrices and scratch for `(nx, nu, N)`: the prediction,
/// `Q_bar`, `R_bar`, `Q_bar B_bar`, `H`, its factor `L`, `F`.
pub(crate) fn condensed_bytes(nx: usize, nu: usize, n: usize) -> Bytes {
    prediction_bytes(nx, nu, n)
        + Bytes::f64s(&[n, nx, n, nx])
        + Bytes::f64s(&[n, nu, n, nu]).times(3)
        + Bytes::f64s(&[n, nx, n, nu])
        + Bytes::f64s(&[n, nu, nx])
        + Bytes::f64s(&[n, sum(&[nx, nu])]).times(2)
}

/// What the memory error says to do about a condensed problem.
pub(crate) const CONDENSED_HINT: &str =
    "use a shorter horizon, or RiccatiMpc (the same problem in O(N) memory)";

/// Byte sizes in messages: `512 B`, `3.2 MiB`, `17.3 GiB`, `≥ 16 EiB` (saturated).
#[derive(Debug, Clone, Copy)]
pub(crate) struct ByteSize(pub(crate) u64);

impl fmt::Display for ByteSize {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0 == u64::MAX {
            return write!(f, "≥ 16 EiB (the size overflows)");
        }
        const UNITS: [&str; 6] = ["KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
        if self.0 < 1024 {
            return write!(f, "{} B", self.0);
        }
        let mut value = self.0 as f64 / 1024.0;
        let mut unit = 0;
        while value >= 1024.0 && unit + 1 < UNITS.len() {
            value /= 1024.0;
            unit += 1;
        }
        write!(f, "{value:.1} {}", UNITS[unit])
    }
}

pub(crate) use recede_linalg::display::Num;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn byte_sizes_and_numbers_print_short() {
        assert_eq!(ByteSize(512).to_string(), "512 B");
        assert_eq!(ByteSize(3 << 20).to_string(), "3.0 MiB");
        assert_eq!(ByteSize(4 << 30).to_string(), "4.0 GiB");
        assert_eq!(
            ByteSize(u64::MAX).to_string(),
            "≥ 16 EiB (the size overflows)"
        );
        assert_eq!(Num(1e300).to_string(), "1e300");
        assert_eq!(Num(0.25).to_string(), "0.25");
        assert_eq!(Num(-3e-7).to_string(), "-3e-7");
        assert_eq!(Num(f64::NAN).to_string(), "NaN");
    }

    #[test]
    fn sizes_saturate_instead_of_overflowing() {
        assert_eq!(Bytes::f64s(&[usize::MAX, 2]).0, u64::MAX);
        assert_eq!(Bytes::f64s(&[3, 4]).0, 96);
        assert_eq!(sum(&[usize::MAX, 1]), usize::MAX);
        assert_eq!((Bytes(u64::MAX) + Bytes(1)).0, u64::MAX);
    }

    /// The figures the docs of [`MAX_WORKSPACE_BYTES`] quote.
    #[test]
    fn documented_condensed_limits_at_arm_size() {
        let fits = |n: usize| condensed_bytes(14, 7, n).0 <= MAX_WORKSPACE_BYTES;
        let largest = (1..5_000).take_while(|&n| fits(n)).last();
        assert_eq!(largest, Some(997));
    }
}
